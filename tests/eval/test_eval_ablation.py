"""examples/eval_ablation.py: Table 2 over seeds, from evaluations it runs or finds."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest

from fast_warp.eval.metrics import MotionSetResult
from fast_warp.eval.report import write_report

TAG = "Episode/success_rate"


def result(succ: float, mpd: float, failures: list[str], tracked: int = 100, protocol="com_ablation"):
    mean = {"mpkpe": 0.2, "mpjpe": 0.1, "vel": 0.3, "slip": 0.05, "mpd": mpd}
    rows = [{"motion": f"c{i}", "success": not f, "frames": 10, "frames_total": 10, "failure": f}
            for i, f in enumerate(failures)]  # fmt: skip
    n = len(failures)
    return MotionSetResult("m", "g1moves_m", protocol, n, succ, mean, dict(mean), tracked, 200, rows)


def found(out: Path, ckpt: Path, r: MotionSetResult, spec="corpus:g1moves_m", protocol="com_ablation"):
    """An earlier evaluation of ``ckpt`` in ``out``, with the record eval_ablation writes beside it."""
    write_report([r], out)
    settings = {"checkpoint_sha256": hashlib.sha256(ckpt.read_bytes()).hexdigest(), "motions": spec,
                "protocol": protocol, "segment_s": None, "motion_root": None}  # fmt: skip
    (out / "eval_settings.json").write_text(json.dumps(settings))


@pytest.fixture
def arms(tmp_path) -> dict[str, list[Path]]:
    out = {}
    for arm in ("nocom", "com"):
        out[arm] = []
        for seed in (0, 1):
            p = tmp_path / f"abl_{arm}_s{seed}.pt"
            p.write_bytes(f"weights {arm} {seed}".encode())
            out[arm].append(p)
    return out


def spec_of(label: str, ckpts: list[Path]) -> str:
    return f"{label}=" + ",".join(map(str, ckpts))


def no_eval(monkeypatch, mod) -> None:
    monkeypatch.setattr(mod.subprocess, "run", lambda *a, **k: pytest.fail("evaluated again"))


def fake_eval(calls: list, r: MotionSetResult):
    def run(cmd):
        calls.append(cmd)
        write_report([r], cmd[cmd.index("--out") + 1])
        return type("Done", (), {"returncode": 0})()

    return run


def test_the_table_is_the_mean_and_std_over_seeds_of_results_found(load_example, tmp_path, arms, monkeypatch):
    mod = load_example("eval_ablation")
    out = tmp_path / "t2" / "g1moves_m"
    nocom = out / "w.o._CoM"
    found(nocom / "abl_nocom_s0", arms["nocom"][0], result(40.0, 0.05, ["", "root_height+ee_height", "x"]))
    found(nocom / "abl_nocom_s1", arms["nocom"][1], result(60.0, 0.07, ["", "", "root_height"], 120))
    found(out / "CoM" / "abl_com_s0", arms["com"][0], result(50.0, 0.04, ["", "", "ee_height"]))
    found(out / "CoM" / "abl_com_s1", arms["com"][1], result(50.0, 0.04, ["", "", ""]))
    no_eval(monkeypatch, mod)
    argv = [spec_of("w.o. CoM", arms["nocom"]), spec_of("CoM", arms["com"]), "--motions", "corpus:g1moves_m",
            "--out", str(tmp_path / "t2")]  # fmt: skip
    assert mod.main(argv) == 0
    text = (tmp_path / "t2" / "table.md").read_text()
    row = "| w.o. CoM | 2 | 50.00 ± 10.00 | 0.0600 ± 0.0100 | 0.0500 ± 0.0000 | 0.1000 ± 0.0000 |"
    assert row + " 110 ± 10 / 200 | 1 / 1 |" in text
    assert "| CoM | 2 | 50.00 ± 0.00 | 0.0400 ± 0.0000 |" in text and text.count("| CoM |") == 1
    assert "**g1moves_m** (3 clips, protocol com_ablation)" in text


def test_a_missing_or_stale_evaluation_is_run_again(load_example, tmp_path, arms, monkeypatch):
    mod = load_example("eval_ablation")
    out, calls = tmp_path / "t2", []
    made = result(100.0, 0.03, [""], protocol="base_comparison")
    monkeypatch.setattr(mod.subprocess, "run", fake_eval(calls, made))
    com = spec_of("com", arms["com"])
    mod.main([com, "--motions", "corpus:g1moves_m,corpus:asap_video", "--motion-root", "/data",
              "--protocol", "base_comparison", "--segment-s", "10", "--out", str(out)])  # fmt: skip
    assert len(calls) == 4
    cmd = calls[0]
    assert cmd[1:3] == ["-m", "fast_warp.eval"] and cmd[cmd.index("--policy") + 1] == str(arms["com"][0])
    for flag, value in (("--motions", "corpus:g1moves_m"), ("--protocol", "base_comparison"),
                        ("--motion-root", "/data"), ("--segment-s", "10.0"),
                        ("--out", str(out / "g1moves_m" / "com" / "abl_com_s0"))):  # fmt: skip
        assert cmd[cmd.index(flag) + 1] == value
    assert calls[-1][calls[-1].index("--out") + 1] == str(out / "asap_video" / "com" / "abl_com_s1")
    again = [com, "--motions", "corpus:g1moves_m", "--motion-root", "/data", "--protocol", "base_comparison",
             "--segment-s", "10", "--out", str(out)]  # fmt: skip
    mod.main(again)  # the same evaluations: read, not repeated
    assert len(calls) == 4
    arms["com"][1].write_bytes(b"a later chunk")  # the stage overwrote the checkpoint: evaluated again
    mod.main(again)
    assert len(calls) == 5 and calls[-1][calls[-1].index("--policy") + 1] == str(arms["com"][1])
    mod.main(again[:-4] + ["--out", str(out)])  # whole clips now, not 10-s pieces: both again
    assert len(calls) == 7 and "--segment-s" not in calls[-1]


def test_results_measured_on_other_clips_or_another_protocol_are_refused(load_example, tmp_path, arms):
    mod = load_example("eval_ablation")
    out = tmp_path / "t2" / "g1moves_m"
    found(out / "a" / "abl_com_s0", arms["com"][0], result(50.0, 0.04, ["", ""]))
    found(out / "b" / "abl_nocom_s0", arms["nocom"][0], result(50.0, 0.04, ["", "", ""]))
    argv = [spec_of("a", arms["com"][:1]), spec_of("b", arms["nocom"][:1]), "--motions", "corpus:g1moves_m",
            "--out", str(tmp_path / "t2")]  # fmt: skip
    with pytest.raises(SystemExit, match="cover different clips or frames"):
        mod.main(argv)
    found(out / "b" / "abl_nocom_s0", arms["nocom"][0], result(50.0, 0.04, [""], protocol="train"),
          protocol="com_ablation")  # fmt: skip
    with pytest.raises(SystemExit, match="not one under protocol com_ablation"):
        mod.main(argv)


def test_one_seed_shows_no_spread_and_a_diverged_policy_is_named(load_example, tmp_path, arms, monkeypatch):
    mod = load_example("eval_ablation")
    r = result(0.0, 0.04, ["root_height"])
    r.nonfinite_actions = 7
    found(tmp_path / "t" / "g1moves_m" / "one" / "abl_com_s0", arms["com"][0], r)
    no_eval(monkeypatch, mod)
    mod.main([spec_of("one", arms["com"][:1]), "--motions", "corpus:g1moves_m", "--out", str(tmp_path / "t")])
    assert "| one | 1 | 0.00 ± – (NaN actions: 7) | 0.0400 ± – |" in (tmp_path / "t" / "table.md").read_text()


def write_chunk(folder: Path, steps: range, value) -> None:
    from torch.utils.tensorboard import SummaryWriter

    with SummaryWriter(str(folder)) as w:
        for i in steps:
            w.add_scalar(TAG, value(i), i)


def test_a_runs_curve_joins_its_resumed_chunks_and_smooths(load_example, tmp_path):
    mod = load_example("eval_ablation")
    write_chunk(tmp_path / "20260101_000000_abl_com_s0", range(0, 5), float)
    write_chunk(tmp_path / "20260101_010000_abl_com_s0_2", range(4, 10), lambda i: 2.0 * i)  # 4 again: wins
    write_chunk(tmp_path / "20260101_000000_abl_nocom_s0", range(0, 3), lambda i: 99.0)  # other runs
    write_chunk(tmp_path / "20260101_000000_old_abl_com_s0", range(0, 3), lambda i: 99.0)
    write_chunk(tmp_path / "20260101_000000_abl_com_s01", range(0, 3), lambda i: 99.0)
    steps, values = mod.run_curve(tmp_path, "abl_com_s0", TAG, 1)
    assert steps.tolist() == list(range(10)) and values.tolist() == [0, 1, 2, 3, 8, 10, 12, 14, 16, 18]
    steps, values = mod.run_curve(tmp_path, "abl_com_s0", TAG, 4)  # up to 4 points, fewer at the start
    assert steps.tolist() == list(range(10))
    assert values[:5].tolist() == pytest.approx([0.0, 0.5, 1.0, 1.5, 3.5])
    with pytest.raises(SystemExit, match="no run folder"):
        mod.run_curve(tmp_path, "abl_com_s1", TAG, 1)


def test_curves_are_plotted_per_arm(load_example, tmp_path, arms, monkeypatch):
    mod = load_example("eval_ablation")
    runs, out = tmp_path / "runs", tmp_path / "t2"
    for arm, ckpts in arms.items():
        for c in ckpts:
            write_chunk(runs / f"20260101_000000_{c.stem}", range(0, 30), lambda i: i / 30)
            found(out / "g1moves_m" / arm / c.stem, c, result(50.0, 0.04, [""]))
    no_eval(monkeypatch, mod)
    args = [spec_of("com", arms["com"]), spec_of("nocom", arms["nocom"]),
            "--motions", "corpus:g1moves_m", "--out", str(out), "--curves", str(runs)]  # fmt: skip
    assert mod.main(args) == 0 and (out / "curves.png").stat().st_size > 0


@pytest.mark.parametrize(
    "arm, message",
    [("nolabel", "expected LABEL=CHECKPOINT"), ("x=", "expected LABEL=CHECKPOINT"),
     ("x=/no/such.pt", "arm 'x': no such checkpoint /no/such.pt")],
)  # fmt: skip
def test_bad_arms_are_refused_by_name(load_example, arm, message, capsys):
    with pytest.raises(SystemExit):
        load_example("eval_ablation").main([arm, "--motions", "corpus:g1moves_m"])
    assert message in capsys.readouterr().err


@pytest.mark.parametrize(
    "extra, message",
    [(["--metrics", "mpd,speed"], "--metrics mpd,speed: choose from"),
     (["--smooth", "5"], "--curve-tag and --smooth only act with --curves"),
     (["--segment-s", "0"], "--segment-s 0.0: must be > 0"),
     (["--protocol", "strict"], "invalid choice: 'strict'"),
     (["--motions", "corpus:g1moves_m,/elsewhere/g1moves_m"], "distinct names")],
)  # fmt: skip
def test_flags_that_cannot_act_are_refused(load_example, arms, extra, message, capsys):
    argv = [spec_of("a", arms["com"]), "--motions", "corpus:g1moves_m", *extra]
    with pytest.raises(SystemExit):
        load_example("eval_ablation").main(argv)
    assert message in capsys.readouterr().err


def test_arms_that_would_share_a_folder_are_refused(load_example, arms, capsys):
    mod = load_example("eval_ablation")
    for other in ("a_B", "..", "A b"):
        with pytest.raises(SystemExit):
            mod.main([f"a b={arms['com'][0]}", f"{other}={arms['nocom'][0]}", "--motions", "corpus:m"])
        assert "arm labels must differ as folder names" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        mod.main([f"a={arms['com'][0]},{arms['com'][0]}", "--motions", "corpus:m"])
    assert "two checkpoints share a name" in capsys.readouterr().err
