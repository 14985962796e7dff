"""Batched evaluation in TrackingEnv: plan, per-world bookkeeping, tracked frames (zero-action policy)."""

from pathlib import Path

import numpy as np
import pytest
import torch

from fast_warp.eval.policies import TorchPolicy
from fast_warp.eval.rollout_runner import make_plan


def test_make_plan_segments():
    p = make_plan(np.array([101, 31]), 50.0, segment_s=0.8)
    assert p.clip.tolist() == [0, 0, 0, 1] and p.steps.tolist() == [40, 40, 20, 30]
    np.testing.assert_allclose(p.start, [0.0, 0.8, 1.6, 0.0])
    assert make_plan(np.array([101]), 50.0).steps.tolist() == [100]


class Zero(torch.nn.Module):
    def forward(self, obs):
        return torch.zeros(obs["policy"].shape[0], 29)


@pytest.fixture(scope="module")
def env():
    from fast_warp.env.config import EnvConfig
    from fast_warp.env.tracking import TrackingEnv
    from fast_warp.eval.rollout_runner import eval_env_config
    from fast_warp.motions.sets import motion_files

    clip = str(motion_files("bundled:stable")[0])
    return TrackingEnv(eval_env_config(EnvConfig(), clip, "base_comparison", 3, "cpu"))


def test_short_segments_all_tracked(env):
    from fast_warp.eval.rollout_runner import evaluate_in_env

    length = int(env.motions.host["clip_length"][0])
    seg = 0.3  # the default pose holds 0.3 s from any reference state
    res = evaluate_in_env(TorchPolicy(Zero()), env, segment_s=seg, record=True)
    plan = make_plan(env.motions.host["clip_length"], 50.0, seg)
    assert res.per_motion["frames"][0] == res.frames_total[0] == length - 2
    assert res.per_motion["success"][0]
    assert 0.0 < res.per_motion["mpjpe"][0] < 1.0 and 0.0 <= res.per_motion["mpkpe"][0] < 0.3
    assert res.trajectories["qpos"].shape == (len(plan.clip), 15, 36)


def test_whole_clip_fails_and_stops(env):
    from fast_warp.eval.rollout_runner import evaluate_in_env

    res = evaluate_in_env(TorchPolicy(Zero()), env)
    length = int(env.motions.host["clip_length"][0])
    assert not res.per_motion["success"][0]  # standing still cannot follow a whole clip
    assert 0 < res.per_motion["frames"][0] < length - 2


def test_evaluation_stops_once_every_world_failed(env, monkeypatch):
    """Standing still fails a whole clip within seconds; the loop must not step on to the clip's end."""
    from fast_warp.eval import rollout_runner

    steps = []
    plain = env.step
    monkeypatch.setattr(env, "step", lambda a: (steps.append(1), plain(a))[1])
    res = rollout_runner.evaluate_in_env(TorchPolicy(Zero()), env)
    length = int(env.motions.host["clip_length"][0])
    tracked = int(res.per_motion["frames"][0])
    assert len(steps) <= tracked + 2 + rollout_runner.CHECK_EVERY < length - 2


class NaNPolicy(torch.nn.Module):
    def forward(self, obs):
        return torch.full((obs["policy"].shape[0], 29), float("nan"))


def test_nan_policy_is_reported_as_diverged(env):
    from fast_warp.eval.metrics import summarize
    from fast_warp.eval.report import markdown_table
    from fast_warp.eval.rollout_runner import evaluate_in_env

    res = evaluate_in_env(TorchPolicy(NaNPolicy()), env)
    assert res.nonfinite_actions > 0
    summary = summarize(res.per_motion, res.names, res.frames_total, "nan", "set", "base_comparison")
    summary.nonfinite_actions = res.nonfinite_actions
    assert "NaN actions" in markdown_table([summary])
    assert evaluate_in_env(TorchPolicy(Zero()), env).nonfinite_actions == 0


@pytest.mark.parametrize(
    "flag, path, message",
    [
        ("--export-usd", "out/usd", ".usd, .usda or .usdc"),
        ("--export-usd", "out/x.USD", ".usd, .usda or .usdc"),  # as export_usd itself: case matters
        ("--video", "out/clip.avi", ".gif or .mp4"),
    ],
)
def test_cli_rejects_bad_export_paths_before_evaluating(flag, path, message, capsys):
    from fast_warp.eval.__main__ import parse

    with pytest.raises(SystemExit):
        parse(["--policy", "missing.pt", flag, path])
    assert message in capsys.readouterr().err


def test_cli_takes_the_underscore_spelling_of_train_and_adapt_too():
    from fast_warp.eval.__main__ import parse

    head = ["--policy", "p.pt", "--motions", "corpus:g1moves_m"]
    a = parse([*head, "--motion_root", "/m", "--segment_s", "10"])
    b = parse([*head, "--motion-root", "/m", "--segment-s", "10"])
    assert vars(a) == vars(b) and a.motion_root == "/m" and a.segment_s == 10.0


def test_cli_refuses_video_without_offscreen_gl_before_evaluating(monkeypatch, capsys):
    # The video is rendered after the whole evaluation: a missing GL library must fail at parse time.
    import fast_warp.export.video as video
    from fast_warp.eval.__main__ import parse

    monkeypatch.setattr(video, "offscreen_gl_problem", lambda: "no offscreen OpenGL context (test)")
    with pytest.raises(SystemExit):
        parse(["--policy", "missing.pt", "--video", "out/clip.gif"])
    assert "--video: no offscreen OpenGL context (test)" in capsys.readouterr().err


def test_offscreen_gl_problem_names_what_to_install():
    from fast_warp.export.video import offscreen_gl_problem

    problem = offscreen_gl_problem()
    assert problem is None or "apt-get install libosmesa6" in problem


def test_repeats_run_perturbed_copies_and_keep_the_noise_free_table(tmp_path):
    """--repeats K: the usual (noise-free) report, plus K noisy copies of every clip in perturbed.json.
    Two clips the base tells apart (it tracks arm_swings, loses front_kick): the copies' outcomes must
    land on the right clip."""
    import json
    import shutil

    from fast_warp.eval.__main__ import main

    data = Path(__file__).resolve().parents[2] / "fast_warp" / "data"
    clips = tmp_path / "clips"
    clips.mkdir()
    for name in ("arm_swings", "front_kick"):
        shutil.copy(data / "motions" / "stable" / f"{name}.npz", clips)
    base = ["--policy", str(data / "checkpoints" / "base.pt"), "--motions", str(clips)]
    plain = main([*base, "--out", str(tmp_path / "plain")])
    assert [r["success"] for r in plain.per_motion] == [True, False]
    rep = main([*base, "--repeats", "3", "--repeat-noise", "0.2", "--out", str(tmp_path / "rep")])
    assert [r["frames"] for r in rep.per_motion] == [r["frames"] for r in plain.per_motion]
    assert rep.succ == plain.succ  # the report itself is unperturbed
    out = json.loads((tmp_path / "rep" / "perturbed.json").read_text())
    assert out["repeats"] == 3 and out["noise_scale"] == 0.2 and out["succ_noise_free"] == plain.succ
    assert out["clip_success_rate"] == {"arm_swings": 1.0, "front_kick": 0.0}
    assert out["succ_per_copy"] == [50.0, 50.0, 50.0] and out["succ_std"] == 0.0
    assert len(out["frames_per_copy"]) == 3 and out["clips_that_vary"] == []
    assert len(set(out["mpjpe_per_copy"])) == 3  # every copy draws its own noise
    assert not (tmp_path / "plain" / "perturbed.json").exists()


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--repeats", "0"], "--repeats 0: must be >= 1"),
        (["--repeat-noise", "0.1"], "only read with --repeats K > 1"),
        (["--repeats", "2", "--repeat-noise", "0"], "must be a finite number > 0"),
        (["--repeats", "2", "--policy", "twist2"], "--repeats: only for the batched env"),
    ],
)
def test_repeats_flags_are_checked_before_evaluating(argv, message, capsys):
    from fast_warp.eval.__main__ import parse

    with pytest.raises(SystemExit):
        parse(["--policy", "fast_warp/data/checkpoints/base.pt", *argv])
    assert message in capsys.readouterr().err
