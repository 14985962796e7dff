"""examples/pareto_across.py: one Pareto plot from a variant comparison and a coefficient sweep."""

from __future__ import annotations

from pathlib import Path

import pytest

from fast_warp import adapt, adapt_report
from fast_warp.eval.metrics import MotionSetResult


def res(succ: float, split: str) -> MotionSetResult:
    mean = {k: 0.1 for k in adapt_report.EVAL_METRICS}
    return MotionSetResult("m", f"{split} set", "train", 4, succ, mean, dict(mean), 10, 20)


def folder(tmp_path: Path, name: str, runs: list[tuple[str, object, int]], settings: dict) -> Path:
    """A results.json with a base row and (variant, swept value, seed) runs."""
    rows = [{"variant": "base (before)", "seed": None, "target": res(25, "target"), "source": res(100, "s")}]
    for variant, value, seed in runs:
        row = {"variant": variant, "seed": seed, "target": res(50 + seed, "target"), "source": res(90, "s")}
        rows.append(row if value is None else {**row, "setting": value})
    d = tmp_path / name
    d.mkdir()
    adapt.write_results(adapt.AdaptRun(), settings, rows, d / "results.json")
    return d


COMMON = {"motions": "corpus:m", "budget": 50, "base_sha256": "ab", "parseval_coef": 1e-7, "std_mode": "base",
          "residual_init": "auto", "parseval_scale": 2.0}  # fmt: skip


def test_points_from_a_comparison_and_a_sweep(tmp_path, load_example):
    script = load_example("pareto_across")
    cmp = folder(tmp_path, "cmp", [(v, None, s) for v in ("residual", "fast", "scratch") for s in (0, 1)],
                 {**COMMON, "kl_coef": 1e-4, "sweep": None})  # fmt: skip
    sweep = folder(tmp_path, "sweep", [("fast", k, s) for k in (1e-4, 0.1) for s in (0, 1)],
                   {**COMMON, "sweep": "kl_coef"})  # fmt: skip
    groups, marked = script.gather([cmp, sweep], {"scratch"})
    assert list(groups) == ["base (before)", "residual", "fast", "fast kl_coef=0.0001", "fast kl_coef=0.1"]
    assert [len(g) for g in groups.values()] == [1, 2, 2, 2, 2]
    assert marked == {"fast", "fast kl_coef=0.0001"}  # the paper's (λ_p, λ_k), from either folder
    held = folder(tmp_path, "h", [("fast", 1e-4, 0)], {**COMMON, "parseval_coef": 1e-4, "sweep": "kl_coef"})
    assert script.gather([held], set())[1] == set()  # λ_k at the paper's, but λ_p is not
    std = {k: v for k, v in COMMON.items() if k != "std_mode"}
    stds = folder(tmp_path, "std", [("fast", m, 0) for m in ("base", "shared")],
                  {**std, "kl_coef": 1e-4, "sweep": "std_mode"})  # fmt: skip
    assert script.gather([stds], set())[1] == {"fast std_mode=base"}  # the paper's preset: the base's std
    out = tmp_path / "p.png"
    script.main([str(cmp), str(sweep), "--out", str(out)])
    assert out.stat().st_size > 1000


def test_folders_that_are_not_comparable_or_clash_are_refused(tmp_path, load_example):
    script = load_example("pareto_across")
    a = folder(tmp_path, "a", [("fast", None, 0)], {**COMMON, "kl_coef": 1e-4, "sweep": None})
    b = folder(tmp_path, "b", [("fast", None, 0)], {**COMMON, "kl_coef": 0.1, "sweep": None})
    with pytest.raises(SystemExit, match="label.s. fast of .*b are also an earlier folder's"):
        script.gather([a, b], set())
    c = folder(tmp_path, "c", [("fast", 0.1, 0)], {**COMMON, "budget": 20, "sweep": "kl_coef"})
    with pytest.raises(SystemExit, match="not comparable .*budget: 50 in .*a, 20 here"):
        script.gather([a, c], set())
    # a folder from before eval_deterministic existed reads as False: one evaluated with it is refused
    d = folder(tmp_path, "d", [("fast", 0.1, 0)], {**COMMON, "eval_deterministic": True, "sweep": "kl_coef"})
    with pytest.raises(SystemExit, match="eval_deterministic: False in .*a, True here"):
        script.gather([a, d], set())
    e = folder(tmp_path, "e", [("fast", "shared", 0)], {**COMMON, "std_mode": None, "sweep": "std_mode"})
    f = folder(tmp_path, "f", [("kl", None, 0)], {**COMMON, "std_mode": "learned", "sweep": None})
    assert "fast std_mode=shared" in script.gather([a, e], set())[0]  # a std_mode sweep may differ in it
    for order in ([a, f], [e, a, f]):  # also when the first folder sweeps std_mode
        with pytest.raises(SystemExit, match="std_mode: 'base' in .*a, 'learned' here"):
            script.gather(order, set())
