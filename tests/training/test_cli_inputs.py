"""CLI input checks: one line naming the problem, exit code 2, no run folder for a run that never started."""

import json
import os
from dataclasses import replace

import pytest

from fast_warp import train as train_cli
from fast_warp.atomic import atomic_write_text


def _fails(capsys, fn, argv, match: str) -> None:
    with pytest.raises(SystemExit) as e:
        fn(argv)
    assert e.value.code == 2 or (isinstance(e.value.code, str) and match in e.value.code)
    err = capsys.readouterr().err + (e.value.code if isinstance(e.value.code, str) else "")
    assert match in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize(
    ("flags", "match"),
    [
        (["--max_iterations", "0"], "--max_iterations 0: must be >= 1"),
        (["--train.num_mini_batches", "0"], "--train.num_mini_batches 0"),
        (["--env.num_worlds", "0"], "--env.num_worlds 0"),
        (["--resume", "missing.pt"], "checkpoint not found: missing.pt"),
    ],
)
def test_train_refuses_bad_input_before_making_a_run(tmp_path, capsys, flags, match):
    _fails(capsys, train_cli.main, ["--out", str(tmp_path / "runs"), *flags], match)
    assert not (tmp_path / "runs").exists()


def test_train_refuses_a_truncated_resume_checkpoint(tmp_path, capsys):
    bad = tmp_path / "cut.pt"
    bad.write_bytes(b"PK\x03\x04 truncated")
    _fails(capsys, train_cli.main, ["--out", str(tmp_path / "runs"), "--resume", str(bad)], "cannot read")


def test_same_run_name_in_one_second_gets_its_own_folder(tmp_path, monkeypatch):
    monkeypatch.setattr(train_cli.time, "strftime", lambda fmt: "20250101_000000")
    a, b = (train_cli.new_run_dir(str(tmp_path), "x") for _ in range(2))
    assert a.name == "20250101_000000_x" and b.name == "20250101_000000_x_2" and a.is_dir() and b.is_dir()


def test_adapt_refuses_negative_budget_before_loading(tmp_path):
    from fast_warp import adapt

    with pytest.raises(SystemExit, match="--budget -1: must be >= 1"):
        adapt.main(["--budget", "-1", "--base", str(tmp_path / "missing.pt"), "--out", str(tmp_path / "o")])
    assert not (tmp_path / "o").exists()


def test_atomic_write_replaces_whole_file_and_leaves_no_temp(tmp_path, monkeypatch):
    path = atomic_write_text(tmp_path / "config.json", json.dumps({"a": 1}))
    monkeypatch.setattr(os, "replace", lambda *a: (_ for _ in ()).throw(OSError("disk full")))
    with pytest.raises(OSError):
        atomic_write_text(path, json.dumps({"a": 2}))
    assert json.loads(path.read_text()) == {"a": 1} and os.listdir(tmp_path) == ["config.json"]


@pytest.mark.slow
def test_resume_under_another_preset_is_one_line_and_leaves_no_run(tmp_path, capsys):
    """The shipped base.pt is the paper-size MoE; resuming it under the CPU preset's small MoE fails."""
    from pathlib import Path

    base = Path(train_cli.__file__).parent / "data" / "checkpoints" / "base.pt"
    runs = tmp_path / "runs"
    argv = ["--out", str(runs), "--resume", str(base), "--env.num_worlds", "2", "--max_iterations", "1"]
    _fails(capsys, train_cli.main, argv, "does not fit this run")
    assert not runs.exists() or not any(runs.iterdir())


@pytest.mark.parametrize(
    ("flag", "value", "match"),
    [
        ("--env.sim.scene.timestep", "0", "must be in (0, 0.05] s"),
        ("--env.sim.substeps", "0", "sim.substeps 0 must be >= 1"),
        ("--env.sim.scene.foot_friction", "-1", "must be > 0"),
    ],
)
def test_physics_settings_are_checked_when_parsed(tmp_path, capsys, flag, value, match):
    with pytest.raises(SystemExit) as e:
        train_cli.main(["--out", str(tmp_path / "runs"), flag, value])
    assert e.value.code == 2 and match in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()


def test_adapt_motion_root_replaces_the_base_runs():
    from fast_warp.adapt import AdaptRun, adapt_env_config
    from fast_warp.env import EnvConfig

    base = EnvConfig(motion_root="/training/machine/motions", device="cuda:0", seed=3)
    cfg = adapt_env_config(base, AdaptRun(motion_root="/here/motions", device="cpu", seed=1))
    assert (cfg.motion_root, cfg.device, cfg.seed) == ("/here/motions", "cpu", 1)
    # the training machine's folder does not exist here: not used (tests/training/test_adapt_ppo.py has
    # the whole order: flag, $FAST_WARP_MOTIONS, the stored folder where it exists)
    assert adapt_env_config(base, AdaptRun()).motion_root in (None, os.environ.get("FAST_WARP_MOTIONS"))


def test_adapt_trains_with_the_base_runs_terminations_unless_told_otherwise():
    from fast_warp.adapt import AdaptRun, adapt_env_config
    from fast_warp.env import EnvConfig

    base = EnvConfig(termination_protocol="base_comparison")
    assert adapt_env_config(base, AdaptRun()).termination_protocol == "base_comparison"
    assert adapt_env_config(base, AdaptRun(train_protocol="train")).termination_protocol == "train"
    with pytest.raises(SystemExit, match="--train_protocol 'strict': choose one of train, base_comparison"):
        adapt_env_config(base, AdaptRun(train_protocol="strict"))


def test_config_changes_name_what_a_resumed_run_trains_differently():
    stored = train_cli.cc.to_dict(train_cli.default_config("gpu"))
    stored["env"]["rewards"]["sigma_anchor_pos"] = 1.0
    del stored["env"]["episode_length_s"]  # a checkpoint older than a field: nothing to compare
    run = train_cli.default_config("gpu")
    run = replace(run, out="elsewhere", env=replace(run.env, num_worlds=64, seed=3))
    changes = train_cli.config_changes(stored, train_cli.cc.to_dict(run))
    assert changes == ["env.rewards.sigma_anchor_pos: 1.0 in the checkpoint, 0.3 here"]
    assert train_cli.config_changes(stored, stored) == []


def test_train_names_a_missing_corpus_source_before_building_the_env(tmp_path, capsys, monkeypatch):
    """The source check runs before the simulator (whose first build compiles for minutes)."""
    from fast_warp.motions.sets import find_motion_files

    clips = tmp_path / "motions" / "here"
    clips.mkdir(parents=True)
    (clips / "a.csv").write_text("")  # selected, not read: the check opens no clip
    manifest = tmp_path / "c.yaml"
    manifest.write_text("sources:\n  - path: here\n  - path: missing/walks\n")
    monkeypatch.setattr(train_cli, "make_env", lambda cfg: pytest.fail("the env was built"))
    argv = ["--out", str(tmp_path / "runs"), "--env.motions", str(manifest),
            "--env.motion_root", str(tmp_path / "motions")]  # fmt: skip
    _fails(capsys, train_cli.main, argv, "sources[1] 'missing/walks': no clips at")
    assert not (tmp_path / "runs").exists()
    manifest.write_text("sources:\n  - path: here\n")
    assert find_motion_files(str(manifest), str(tmp_path / "motions")) == [clips / "a.csv"]
    assert find_motion_files(str(clips)) == [clips / "a.csv"]
