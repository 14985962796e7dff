"""Report files: Table-1 Markdown/JSON, per-motion CSV, curves from CSV scalars, radar chart."""

import csv
import json

import numpy as np
import pytest

from fast_warp.eval.metrics import summarize
from fast_warp.eval.report import (
    _pyplot,
    load_results,
    plot_curves,
    plot_radar,
    radar_figure,
    radar_scores,
    scalars_figure,
    write_report,
)


def result(method, motion_set, scale, succ):
    per = {"frames": np.array([10, 20]), "success": np.array(succ)}
    per.update({k: scale * np.array([1.0, 3.0]) for k in ("mpkpe", "mpjpe", "vel", "slip", "mpd")})
    return summarize(per, ["a", "b"], np.array([10, 20]), method, motion_set, "base_comparison")


def test_table_csv_json(tmp_path):
    rs = [result("ours", "amass", 0.1, [True, True]), result("twist2", "amass", 0.2, [True, False])]
    table = write_report(rs, tmp_path)
    lines = table.splitlines()
    assert lines[0].startswith("| Method | amass: Succ | amass: E_mpjpe (rad)")
    assert lines[2] == "| ours | 100.00 | 0.200 ± 0.100 | 0.200 ± 0.100 | 0.200 ± 0.100 | 30/30 |"
    assert lines[3].startswith("| twist2 | 50.00 | 0.400 ± 0.200")
    back = load_results(tmp_path / "results.json")
    assert back[1].succ == 50.0 and back[0].mean["mpkpe"] == pytest.approx(0.2)
    rows = list(csv.DictReader((tmp_path / "per_motion.csv").open()))
    assert len(rows) == 4 and rows[3]["motion"] == "b" and rows[3]["success"] == "False"
    assert json.loads((tmp_path / "results.json").read_text())[0]["frames_tracked"] == 30


def test_radar_and_curves(tmp_path):
    target = {
        "fast": result("fast", "t", 0.1, [True, True]),
        "residual": result("residual", "t", 0.2, [True, False]),
    }
    source = {
        "fast": result("fast", "s", 0.2, [True, True]),
        "residual": result("residual", "s", 0.1, [True, True]),
    }
    axes, scores = radar_scores(target, source)
    assert axes[0] == "target Succ" and len(axes) == 8
    np.testing.assert_allclose(scores["fast"], [1, 1, 1, 1, 1, 0.5, 0.5, 0.5])
    np.testing.assert_allclose(scores["residual"], [0.5, 0.5, 0.5, 0.5, 1, 1, 1, 1])
    assert plot_radar(target, source, tmp_path / "radar.png").stat().st_size > 1000
    fig = radar_figure(target, source)
    fig.canvas.draw()
    ax = fig.axes[0]
    assert [t.get_text() for t in ax.get_xticklabels()] == axes
    assert "outer is better" in ax.get_legend().get_title().get_text()
    # every axis label sits wholly outside the chart's outer circle (none runs into the polygons)
    centre = ax.transData.transform((0.0, 0.0))
    radius = np.linalg.norm(ax.transData.transform((0.0, 1.0)) - centre)
    for t in ax.get_xticklabels():
        box = t.get_window_extent()
        nearest = np.clip(centre, [box.x0, box.y0], [box.x1, box.y1])
        assert np.linalg.norm(nearest - centre) > radius, t.get_text()
    _pyplot().close(fig)
    scalars = tmp_path / "run.csv"
    scalars.write_text("step,tag,value\n0,Episode/success_rate,0.1\n1,Episode/success_rate,0.4\n")
    assert plot_curves({"fast": scalars}, "Episode/success_rate", tmp_path / "c.png").stat().st_size > 1000


def test_curves_cli_plots_a_panel_per_tag_and_names_bad_runs(tmp_path):
    from fast_warp.eval import curves

    rows = "".join(f"{i},{t},{v * i}\n" for i in range(5) for t, v in (("A", 0.1), ("B", 2.0)))
    for name in ("a", "b"):
        (tmp_path / f"{name}.csv").write_text("step,tag,value\n" + rows)
    out = curves.main([f"one={tmp_path / 'a.csv'}", f"two={tmp_path / 'b.csv'}", "--tags", "A,B",
                       "--out", str(tmp_path / "c.png")])  # fmt: skip
    from PIL import Image

    assert Image.open(out).size == (2 * 6 * 120, 4 * 120)  # two panels of 6 × 4 inches at 120 dpi
    fig = scalars_figure(
        {"one": {"x/A": ([0, 1], [0, 1]), "x/B": ([0, 1], [1, 0])}}, ["x/A", "x/B"], title="runs"
    )
    assert [a.get_title() for a in fig.axes] == ["x/A", "x/B"]
    assert [a.get_ylabel() for a in fig.axes] == ["A", "B"] and fig._suptitle.get_text() == "runs"
    _pyplot().close(fig)
    with pytest.raises(SystemExit, match="no scalar C"):
        curves.main([f"one={tmp_path / 'a.csv'}", "--tags", "A,C", "--out", str(tmp_path / "d.png")])
    with pytest.raises(SystemExit, match="LABEL=PATH"):
        curves.main([str(tmp_path / "missing.csv"), "--out", str(tmp_path / "e.png")])
