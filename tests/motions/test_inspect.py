import dataclasses
import json

import numpy as np

from fast_warp import robot
from fast_warp.motions.__main__ import main
from fast_warp.motions.annotate import annotate
from fast_warp.motions.inspect import summarize

from .conftest import walking_clip


def test_summary_of_standing_and_hopping():
    n = 50
    stand = annotate(np.tile([0, 0, robot.DEFAULT_ROOT_HEIGHT], (n, 1)), np.tile([1.0, 0, 0, 0], (n, 1)),
                     np.tile(robot.DEFAULT_JOINT_POS, (n, 1)), 50.0, name="stand")  # fmt: skip
    s = summarize(stand)
    assert (s.double_support, s.single_support, s.flight) == (1.0, 0.0, 0.0)
    assert s.root_speed_max < 1e-6 and s.com_cop_max < 0.05 and s.frames == n
    root = np.tile([0, 0, robot.DEFAULT_ROOT_HEIGHT], (n, 1))
    root[20:30, 2] += 0.3  # in the air for 10 frames
    hop_motion = annotate(
        root, np.tile([1.0, 0, 0, 0], (n, 1)), np.tile(robot.DEFAULT_JOINT_POS, (n, 1)), 50.0, name="hop"
    )
    assert summarize(hop_motion).flight == 10 / n


def test_cli_convert_inspect_and_plot(tmp_path, capsys):
    root_pos, root_quat, joints = walking_clip(45, fps=30.0)
    src = tmp_path / "clip.json"
    src.write_text(json.dumps({"fps": 30, "root_pos": root_pos.tolist(), "root_quat": root_quat.tolist(),
                               "joint_pos": joints.tolist()}))  # fmt: skip
    assert main(["convert", str(src), "--out", str(tmp_path / "out")]) == 0
    assert main(["inspect", str(tmp_path / "out" / "clip.npz"), "--plot", str(tmp_path / "clip.png")]) == 0
    text = capsys.readouterr().out
    for needle in (
        "duration    1.46 s, 74 frames",
        "contact     single",
        "CoM-CoP xy  mean",
        "root speed",
        "resampled",
    ):
        assert needle in text
    assert (tmp_path / "clip.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_reports_bad_input(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text(
        json.dumps(
            {"root_pos": [[0, 0, 1]] * 3, "root_quat": [[1, 0, 0, 0]] * 3, "joint_pos": [[0] * 28] * 3}
        )
    )
    assert main(["convert", str(bad), "--out", str(tmp_path)]) == 2
    assert "'joint_pos' has shape (3, 28)" in capsys.readouterr().err


def test_cli_help_names_every_subcommand(capsys):
    try:
        main(["--help"])
    except SystemExit as e:
        assert e.code == 0
    text = capsys.readouterr().out
    assert all(word in text for word in ("convert", "inspect", "synth"))


def test_foot_skate_is_the_speed_of_feet_in_contact(tmp_path, capsys):
    """A standing pose dragged along x at 0.3 m/s: both feet stay in contact and slide at 0.3 m/s (a
    physical robot cannot follow it without slipping); standing still: 0."""
    from fast_warp.motions.inspect import foot_skate

    n, fps, speed = 60, 50.0, 0.3
    root = np.tile([0, 0, robot.DEFAULT_ROOT_HEIGHT], (n, 1)).astype(float)
    quat, joints = np.tile([1.0, 0, 0, 0], (n, 1)), np.tile(robot.DEFAULT_JOINT_POS, (n, 1))
    still = annotate(root.copy(), quat, joints, fps, name="still")
    root[:, 0] = speed * np.arange(n) / fps
    drag = annotate(root, quat, joints, fps, name="drag")
    assert drag.contact.all()
    np.testing.assert_allclose(foot_skate(drag), speed, atol=1e-6)
    assert foot_skate(drag).shape == (2 * n,)  # both feet, every frame
    s = summarize(drag)
    assert abs(s.foot_skate_median - speed) < 1e-6 and abs(s.foot_skate_p90 - speed) < 1e-6
    assert summarize(still).foot_skate_median < 1e-9
    # only the left ankle (roll link) slides, and only the left foot is in contact: the right foot's and
    # every other body's speed must not count
    vel = still.body_lin_vel_w.copy()
    vel[:, robot.body_index("left_ankle_roll_link")] = [0.0, 0.4, 0.0]
    vel[:, robot.body_index("right_ankle_roll_link")] = [5.0, 0.0, 0.0]
    contact = still.contact.copy()
    contact[:, 1] = 0
    one = dataclasses.replace(still, body_lin_vel_w=vel, contact=contact)
    np.testing.assert_allclose(foot_skate(one), 0.4, atol=1e-12)
    assert foot_skate(one).shape == (n,)

    # a folder: one row per clip and the medians; --plot is refused for more than one motion
    for m in (still, drag):
        m.save(tmp_path / f"{m.name}.npz")
    assert main(["inspect", str(tmp_path)]) == 0
    table = capsys.readouterr().out
    assert "| drag | 1.2 | 0 % | 100 % | 0 % |" in table and "| 0.300 | 0.300 |" in table
    assert "| median of 2 clips |" in table and "| 0.150 | 0.150 |" in table
    assert main(["inspect", str(tmp_path), "--plot", str(tmp_path / "x.png")]) == 2
    assert "--plot: one motion only" in capsys.readouterr().err
