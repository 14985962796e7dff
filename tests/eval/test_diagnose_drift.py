"""examples/diagnose_drift.py's decomposition of the root error, on straight-line paths."""

import numpy as np
import pytest


def yaw_quat(theta: np.ndarray) -> np.ndarray:
    return np.stack([np.cos(theta / 2), 0 * theta, 0 * theta, np.sin(theta / 2)], -1)


def test_lag_along_a_straight_path_and_a_sideways_offset(load_example):
    dd = load_example("diagnose_drift")
    t = np.arange(100) / 50.0  # 2 s at 50 Hz
    heading = np.radians(30.0)
    direction = np.array([np.cos(heading), np.sin(heading), 0.0])
    side = np.array([-np.sin(heading), np.cos(heading), 0.0])  # 90° to the left of the path
    ref = (1.0 * t)[:, None] * direction
    robot = (0.5 * t)[:, None] * direction + 0.2 * side  # half the speed, 0.2 m to the left
    q = yaw_quat(np.full(100, heading))
    q_robot = yaw_quat(np.full(100, heading + np.radians(10.0)))
    (row,) = dd.drift_rows(robot[None], ref[None], q_robot[None], q[None], np.array([100]))
    last = t[99]  # 100 frames tracked: the last is index 99
    assert row["along"] == pytest.approx(-0.5 * last, abs=1e-6)
    assert row["across"] == pytest.approx(0.2, abs=1e-6)
    assert row["yaw_last"] == pytest.approx(10.0) and row["yaw_mean"] == pytest.approx(10.0)
    assert row["travel"] == pytest.approx(0.5 * last) and row["ref_travel"] == pytest.approx(1.0 * last)
    assert dd.yaw(yaw_quat(np.array([3.0])))[0] == pytest.approx(3.0)


def test_a_clip_lost_at_once_still_gets_a_row(load_example):
    dd = load_example("diagnose_drift")
    path = np.zeros((1, 5, 3))
    path[0, :, 0] = np.arange(5) * 0.1
    q = yaw_quat(np.zeros((1, 5)))
    for frames in (0, 1, 2):
        (row,) = dd.drift_rows(path, path, q, q, np.array([frames]))
        assert row["along"] == 0.0 and row["ref_travel"] == pytest.approx(0.1)
    still = np.zeros((1, 5, 3))
    (row,) = dd.drift_rows(still + [0.1, 0, 0], still, q, q, np.array([5]))  # no direction of travel
    assert np.isnan(row["along"]) and np.isnan(row["across"]) and row["travel"] == 0.0
