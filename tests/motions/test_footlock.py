"""Foot locking: the root moves so that planted feet stop sliding; joints, height and heading stay."""

import numpy as np
import pytest

from fast_warp import robot
from fast_warp.motions.annotate import annotate
from fast_warp.motions.footlock import lock_feet, root_correction
from fast_warp.motions.inspect import foot_skate

from .conftest import walking_clip


def standing(n: int, speed: float, fps: float = 50.0):
    root = np.tile([0, 0, robot.DEFAULT_ROOT_HEIGHT], (n, 1)).astype(float)
    root[:, 0] = speed * np.arange(n) / fps
    quat, joints = np.tile([1.0, 0, 0, 0], (n, 1)), np.tile(robot.DEFAULT_JOINT_POS, (n, 1))
    return annotate(root, quat, joints, fps, name=f"drag{speed}")


def test_a_dragged_standing_pose_stops_and_keeps_everything_else():
    drag = standing(60, 0.3)
    assert foot_skate(drag).mean() == pytest.approx(0.3, abs=1e-6)
    locked = lock_feet(drag)
    root = robot.body_index(robot.ROOT_BODY)
    np.testing.assert_allclose(locked.body_pos_w[:, root, :2], 0.0, atol=1e-6)  # both feet planted: no travel
    np.testing.assert_allclose(locked.body_pos_w[:, root, 2], drag.body_pos_w[:, root, 2], atol=1e-6)
    np.testing.assert_allclose(locked.joint_pos, drag.joint_pos, atol=1e-6)
    np.testing.assert_allclose(locked.body_quat_w, drag.body_quat_w, atol=1e-6)  # float32 storage
    assert foot_skate(locked).max() < 1e-6
    assert "foot lock" in locked.preprocessing[-1] and "travel 0.35 -> 0.00 m" in locked.preprocessing[-1]


def test_the_correction_is_minus_the_mean_slide_of_the_planted_feet():
    """Independent of the annotation: one planted foot sliding 1 cm/frame in x, the other in the air;
    then both planted, sliding 1 and 3 cm/frame in y (mean 2)."""
    m = standing(6, 0.0)
    pos = m.body_pos_w.copy()
    left, right = (robot.body_index(f) for f in ("left_ankle_roll_link", "right_ankle_roll_link"))
    pos[:, left, 0] += 0.01 * np.arange(6)
    pos[3:, left, 1] += 0.01 * np.arange(3)
    pos[3:, right, 1] += 0.03 * np.arange(3)
    contact = np.ones((6, 2))
    contact[:3, 1] = 0.0  # the right foot joins at frame 3
    m.body_pos_w, m.contact = pos, contact
    shift = root_correction(m)
    # x: the left foot alone until frame 3, then both (the right one still): half the left's slide
    expected_x = np.array([0, -0.01, -0.02, -0.03, -0.035, -0.04])
    expected_y = np.array([0, 0, 0, 0, -0.02, -0.04])  # both planted from frame 3: mean slide 2 cm/frame
    np.testing.assert_allclose(shift[:, 0], expected_x, atol=1e-7)  # motions store float32
    np.testing.assert_allclose(shift[:, 1], expected_y, atol=1e-7)


def test_a_stepping_clip_keeps_its_joints_and_skates_less():
    root_pos, root_quat, joints = walking_clip(120, fps=50.0)
    walk = annotate(root_pos, root_quat, joints, 50.0, name="walk")
    locked = lock_feet(walk)
    np.testing.assert_allclose(locked.joint_pos, walk.joint_pos, atol=1e-6)
    assert np.median(foot_skate(walk)) > 0.2  # the synthetic walk skates (0.32 m/s)
    assert np.median(foot_skate(locked)) < 0.6 * np.median(foot_skate(walk))  # 0.13 m/s
