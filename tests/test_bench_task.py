"""The task and env benchmarks run end to end on the CPU (4 worlds, 2 steps) and print their tables."""

import pytest
import warp as wp

from fast_warp.bench.__main__ import main
from fast_warp.bench.task import GROUPS, bench_env, bench_task


@pytest.fixture(autouse=True)
def _quiet():
    wp.config.quiet = True


def test_bench_task_runs(capsys):
    rows = bench_task([4], steps=2, device="cpu")
    (r,) = rows
    keys = {"worlds", "physics_ms", "kernels_ms", "twin_ms", "kernels_pct", "twin_pct", "speedup"}
    keys |= {f"{g}_{k}" for g in GROUPS for k in ("kernels_ms", "twin_ms", "speedup")}
    keys |= {"rekinematics_ms", "kinematics_ms", "reset_fast_ms", "reset_old_ms"}  # both reset paths
    keys |= {"kinematics_reset_ms"}  # the fast path's masked refresh of the reset worlds
    assert keys <= set(r) and r["worlds"] == 4
    assert all(r[k] > 0 for k in keys - {"worlds"})
    out = capsys.readouterr().out
    assert "| worlds | physics ms/step | kernels ms/step (% phys) | torch twin ms/step (% phys) |" in out
    assert all(f"{g} ×" in out for g in GROUPS) and "mjw re-kinematics" in out
    head = "| reset (previous) | mjw re-kinematics | previous total | reset (fast) | "
    head += "fused kinematics (reset worlds) |"
    assert head in out


def test_bench_env_runs(capsys):
    main(["env", "--num_worlds", "4", "--steps", "2", "--device", "cpu"])
    out = capsys.readouterr().out
    assert (
        "| worlds | TrackingEnv env-steps/s | BatchedSim env-steps/s |" in out and "tracking overhead" in out
    )
    assert "| eager env ms/step | eager overhead | graph speed-up | env/physics |" in out
    assert "| previous reset env ms/step | previous reset env/physics |" in out
    assert "eager (no env graph on this device)" in out  # CPU: capture_graph is ignored
    (r,) = bench_env([4], steps=2, device="cpu")
    assert r["env_sps"] > 0 and r["physics_sps"] > 0 and r["overhead_pct"] > -100.0
    assert r["eager_env_sps"] > 0 and r["graph"] is False
    assert r["old_reset_env_ms"] > 0 and r["env_over_physics"] > 0


def test_graph_agreement_on_cpu_compares_identical_eager_runs():
    from fast_warp.bench.task import graph_agreement

    check = graph_agreement(4, 3, "cpu")
    assert check["graph"] is False  # the CPU never captures: the table must not claim a graph
    for pair in ("graph_vs_eager", "eager_vs_eager"):  # same seed on the CPU: bit-identical runs
        assert all(v == 0.0 for v in check[pair].values()), check[pair]


def test_bench_cli_spells_the_world_count_num_worlds(capsys):
    with pytest.raises(SystemExit):  # old spelling: accepted with a note; --steps 0 stops before any run
        main(["physics", "--worlds", "4", "--steps", "0"])
    err = capsys.readouterr().err
    assert "--worlds is deprecated; use --num_worlds" in err and "--steps 0: must be >= 1" in err
    with pytest.raises(SystemExit):
        main(["physics", "--num_worlds", "0"])
    assert "expected comma-separated world counts >= 1" in capsys.readouterr().err
