"""examples/eval_ablation.py: Table 2 over seeds, from evaluations it runs or finds."""

from __future__ import annotations

from pathlib import Path

import pytest

from fast_warp.eval.metrics import MotionSetResult
from fast_warp.eval.report import write_report


def result(succ: float, mpd: float, failures: list[str], tracked: int = 100) -> MotionSetResult:
    mean = {"mpkpe": 0.2, "mpjpe": 0.1, "vel": 0.3, "slip": 0.05, "mpd": mpd}
    rows = [{"motion": f"c{i}", "success": not f, "frames": 10, "frames_total": 10, "failure": f}
            for i, f in enumerate(failures)]  # fmt: skip
    n = len(failures)
    return MotionSetResult("m", "g1moves_m", "com_ablation", n, succ, mean, dict(mean), tracked, 200, rows)


@pytest.fixture
def arms(tmp_path) -> dict[str, list[Path]]:
    out = {}
    for arm in ("nocom", "com"):
        out[arm] = []
        for seed in (0, 1):
            p = tmp_path / f"abl_{arm}_s{seed}.pt"
            p.write_bytes(b"weights")
            out[arm].append(p)
    return out


def test_the_table_is_the_mean_and_std_over_seeds_of_results_found(load_example, tmp_path, arms, monkeypatch):
    mod = load_example("eval_ablation")
    out = tmp_path / "t2"
    found = {("w.o._CoM", "abl_nocom_s0"): result(40.0, 0.05, ["", "root_height+ee_height", "ee_height"]),
             ("w.o._CoM", "abl_nocom_s1"): result(60.0, 0.07, ["", "", "root_height"], tracked=120),
             ("CoM", "abl_com_s0"): result(50.0, 0.04, ["", "", "ee_height"]),
             ("CoM", "abl_com_s1"): result(50.0, 0.04, ["", "", ""])}  # fmt: skip
    for (arm, stem), r in found.items():
        write_report([r], out / "g1moves_m" / arm / stem)
    monkeypatch.setattr(mod.subprocess, "run", lambda *a, **k: pytest.fail("evaluated again"))
    nocom = "w.o. CoM=" + ",".join(map(str, arms["nocom"]))
    com = "CoM=" + ",".join(map(str, arms["com"]))
    assert mod.main([nocom, com, "--motions", "corpus:g1moves_m", "--out", str(out)]) == 0
    text = (out / "table.md").read_text()
    row = "| w.o. CoM | 2 | 50.00 ± 10.00 | 0.0600 ± 0.0100 | 0.0500 ± 0.0000 | 0.1000 ± 0.0000 |"
    assert row + " 110 ± 10 / 200 | 1 / 1 |" in text
    assert "| CoM | 2 | 50.00 ± 0.00 | 0.0400 ± 0.0000 |" in text and text.count("| CoM |") == 1
    assert "**g1moves_m** (3 clips, protocol com_ablation)" in text


def test_a_missing_evaluation_is_run_with_the_tables_settings(load_example, tmp_path, arms, monkeypatch):
    mod = load_example("eval_ablation")
    out, calls = tmp_path / "t2", []

    def fake_eval(cmd):
        calls.append(cmd)
        write_report([result(100.0, 0.03, [""])], cmd[cmd.index("--out") + 1])
        return type("Done", (), {"returncode": 0})()

    monkeypatch.setattr(mod.subprocess, "run", fake_eval)
    com = "com=" + ",".join(map(str, arms["com"]))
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
    mod.main([com, "--motions", "corpus:g1moves_m", "--out", str(out)])  # all found now
    assert len(calls) == 4


@pytest.mark.parametrize(
    "arm, message",
    [("nolabel", "expected LABEL=CHECKPOINT"), ("x=", "expected LABEL=CHECKPOINT"),
     ("x=/no/such.pt", "arm 'x': no such checkpoint /no/such.pt")],
)  # fmt: skip
def test_bad_arms_are_refused_by_name(load_example, arm, message, capsys):
    with pytest.raises(SystemExit):
        load_example("eval_ablation").main([arm, "--motions", "corpus:g1moves_m"])
    assert message in capsys.readouterr().err


def test_two_arms_under_one_label_or_an_unknown_metric_are_refused(load_example, arms, capsys):
    mod = load_example("eval_ablation")
    a = "a b=" + str(arms["com"][0])
    with pytest.raises(SystemExit):
        mod.main([a, "a_b=" + str(arms["nocom"][0]), "--motions", "corpus:g1moves_m"])
    assert "arm labels must differ" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        mod.main([a, "--motions", "corpus:g1moves_m", "--metrics", "mpd,speed"])
    assert "--metrics mpd,speed: choose from" in capsys.readouterr().err


def write_chunk(folder: Path, steps: range, value) -> None:
    from torch.utils.tensorboard import SummaryWriter

    with SummaryWriter(str(folder)) as w:
        for i in steps:
            w.add_scalar("Episode/success_rate", value(i), i)


def test_a_runs_curve_joins_its_resumed_chunks_and_smooths(load_example, tmp_path):
    mod = load_example("eval_ablation")
    write_chunk(tmp_path / "20260101_000000_abl_com_s0", range(0, 5), float)
    write_chunk(tmp_path / "20260101_010000_abl_com_s0", range(4, 10), lambda i: 2.0 * i)  # 4 again: wins
    write_chunk(tmp_path / "20260101_000000_abl_nocom_s0", range(0, 3), lambda i: 99.0)  # another run
    steps, values = mod.run_curve(tmp_path, "abl_com_s0", "Episode/success_rate", 1)
    assert steps.tolist() == list(range(10)) and values.tolist() == [0, 1, 2, 3, 8, 10, 12, 14, 16, 18]
    steps, values = mod.run_curve(tmp_path, "abl_com_s0", "Episode/success_rate", 4)
    assert steps.tolist() == list(range(3, 10)) and values[0] == pytest.approx(1.5)
    with pytest.raises(SystemExit, match="no run folder"):
        mod.run_curve(tmp_path, "abl_com_s1", "Episode/success_rate", 1)


def test_curves_are_plotted_per_arm(load_example, tmp_path, arms, monkeypatch):
    mod = load_example("eval_ablation")
    runs, out = tmp_path / "runs", tmp_path / "t2"
    for arm, ckpts in arms.items():
        for c in ckpts:
            write_chunk(runs / f"20260101_000000_{c.stem}", range(0, 30), lambda i: i / 30)
            write_report([result(50.0, 0.04, [""])], out / "g1moves_m" / arm / c.stem)
    monkeypatch.setattr(mod.subprocess, "run", lambda *a, **k: pytest.fail("evaluated again"))
    args = ["com=" + ",".join(map(str, arms["com"])), "nocom=" + ",".join(map(str, arms["nocom"])),
            "--motions", "corpus:g1moves_m", "--out", str(out), "--curves", str(runs)]  # fmt: skip
    assert mod.main(args) == 0 and (out / "curves.png").stat().st_size > 0
