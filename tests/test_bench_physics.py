"""The physics benchmark's speed table: settings, baseline row, and one tiny CPU run of every mode."""

import pytest
import warp as wp

from fast_warp.bench.__main__ import main
from fast_warp.bench.physics import POLICY_DT, Physics, physics_variants


@pytest.fixture(autouse=True)
def _quiet():
    wp.config.quiet = True


def test_variants_start_with_the_faithful_baseline():
    v = physics_variants(["full", "floor", "corpus"], [10, 5], [20], [4, 2])
    assert v[0] == Physics() == Physics("full", 10, 20, 4)
    assert v[1:] == [Physics("floor"), Physics("corpus"), Physics(iterations=5), Physics(substeps=2)]
    grid = physics_variants(["full", "floor"], [10, 5], [20], [4], grid=True)
    assert grid[0] == Physics() and len(grid) == 4 and len(set(grid)) == 4


def test_substeps_keep_the_policy_step():
    cfg = Physics(substeps=2, iterations=3).sim_config(4, "cpu")
    assert cfg.substeps == 2 and cfg.scene.timestep * cfg.substeps == pytest.approx(POLICY_DT)
    assert POLICY_DT == pytest.approx(0.02)
    assert cfg.scene.iterations == 3 and cfg.scene.collisions == "full"


def test_bench_physics_runs_every_mode(capsys):
    main(["physics", "--num_worlds", "2", "--steps", "1", "--device", "cpu", "--collisions", "floor,corpus"])
    out = capsys.readouterr().out
    assert "| self pairs |" in out and "ratio" in out
    rows = [line for line in out.splitlines() if line.strip().startswith("2 |")]
    assert [r.split("|")[1].split()[0] for r in rows] == ["full", "floor", "corpus"]
    assert [int(r.split("|")[2]) for r in rows] == [469, 0, 183] and rows[0].endswith("1.000")


def test_physics_options_are_refused_elsewhere(capsys):
    with pytest.raises(SystemExit):
        main(["env", "--collisions", "floor"])
    assert "only for the physics benchmark" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["physics", "--collisions", "none"])
    assert "expected comma-separated full, floor, corpus" in capsys.readouterr().err
