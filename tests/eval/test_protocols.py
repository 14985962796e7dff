"""Protocols terminate exactly at their documented thresholds (NumPy test = env kernel's config)."""

import numpy as np
import pytest

from fast_warp import robot
from fast_warp.eval.protocols import REASON_BITS, describe, failure_bits, protocol_config

ROOT, ANCHOR = robot.body_index(robot.ROOT_BODY), robot.body_index(robot.ANCHOR_BODY)
HAND = robot.body_index(robot.HAND_BODIES[0])


def state():
    pos = np.zeros((30, 3))
    pos[:, 2] = 0.8
    quat = np.tile([1.0, 0, 0, 0], (30, 1))
    return pos, quat


def bits(name, dpos=None, body=ROOT, tilt=0.0):
    ref_pos, ref_quat = state()
    pos, quat = ref_pos.copy(), ref_quat.copy()
    if dpos is not None:
        pos[body] += dpos
    quat[ANCHOR] = [np.cos(tilt / 2), np.sin(tilt / 2), 0, 0]  # roll by tilt
    return failure_bits(protocol_config(name), pos, quat, ref_pos, ref_quat)


@pytest.mark.parametrize("name", ["train", "base_comparison", "com_ablation"])
def test_root_height_025(name):
    assert bits(name, [0, 0, -0.249]) == 0
    assert bits(name, [0, 0, -0.251]) & REASON_BITS["root_height"]


def test_anchor_orientation_only_in_train():
    tilt = np.arccos(1 - 0.81)  # gravity-z error 0.81 > 0.8
    assert bits("train", tilt=np.arccos(1 - 0.79)) == 0
    assert bits("train", tilt=tilt) == REASON_BITS["anchor_gravity"]
    assert bits("base_comparison", tilt=tilt) == 0 and bits("com_ablation", tilt=tilt) == 0


@pytest.mark.parametrize(
    ("name", "limit"), [("train", 0.25), ("base_comparison", 0.25), ("com_ablation", 0.5)]
)
def test_end_effector_height(name, limit):
    assert bits(name, [0, 0, limit - 0.01], body=HAND) == 0
    assert bits(name, [0, 0, limit + 0.01], body=HAND) == REASON_BITS["ee_height"]


@pytest.mark.parametrize(
    ("name", "limit"), [("train", None), ("base_comparison", 2.0), ("com_ablation", 1.5)]
)
def test_root_position(name, limit):
    far = [3.0, 0, 0] if limit is None else [limit * 0.6 + 0.01, limit * 0.8, 0]
    if limit is None:
        assert bits(name, far) == 0
    else:
        assert bits(name, [limit * 0.6 - 0.01, limit * 0.8, 0]) == 0
        assert bits(name, far) == REASON_BITS["root_pos"]


def test_nonfinite_and_unknown():
    pos, quat = state()
    assert failure_bits(protocol_config("train"), pos, quat, pos, quat, state_finite=False) == 16
    with pytest.raises(ValueError):
        protocol_config("nope")
    assert "root position > 2.0 m" in describe("base_comparison")
