"""Preprocessing/augmentation: height adjustment, retiming, knee perturbation, pipeline."""

from __future__ import annotations

import numpy as np
import pytest

from fast_warp import robot
from fast_warp.motions.annotate import forward_kinematics
from fast_warp.motions.augment import (
    KNEE_CHAINS,
    AugmentConfig,
    Kinematics,
    adjust_height,
    augment_motion,
    lowest_foot_height,
    perturb_knees,
    retime,
)
from fast_warp.motions.format import load_motion
from fast_warp.motions.synth import bundled_motion_dir
from fast_warp.npquat import quat_conj, quat_mul


@pytest.fixture(scope="module")
def clip() -> Kinematics:
    return Kinematics.from_motion(load_motion(bundled_motion_dir() / "walk_in_place.npz"))


def test_adjust_height_puts_p25_foot_height_on_target(clip):
    raised = clip.root_pos + np.array([0.0, 0.0, 0.1])
    out = adjust_height(raised, clip.root_quat, clip.joint_pos, target=0.02)
    height = lowest_foot_height(out, clip.root_quat, clip.joint_pos)
    assert np.percentile(height, 25) == pytest.approx(0.02, abs=1e-9)
    np.testing.assert_allclose(out[:, :2], raised[:, :2])
    assert np.ptp(out[:, 2] - raised[:, 2]) < 1e-12  # one offset for the whole clip


def test_retime_changes_duration_by_one_over_factor(clip):
    pos, quat, joints = retime(clip.root_pos, clip.root_quat, clip.joint_pos, clip.fps, 2.0)
    assert pos.shape[0] == (clip.num_frames - 1) // 2 + 1
    np.testing.assert_allclose(pos, clip.root_pos[::2][: pos.shape[0]], atol=1e-12)
    np.testing.assert_allclose(joints, clip.joint_pos[::2][: pos.shape[0]], atol=1e-12)
    slow, _, _ = retime(clip.root_pos, clip.root_quat, clip.joint_pos, clip.fps, 0.8)
    assert (slow.shape[0] - 1) / clip.fps == pytest.approx(
        (clip.num_frames - 1) / clip.fps / 0.8, abs=1 / clip.fps
    )
    with pytest.raises(ValueError, match="factor"):
        retime(clip.root_pos, clip.root_quat, clip.joint_pos, clip.fps, 0.0)


def test_knee_perturbation_keeps_foot_pitch():
    rng = np.random.default_rng(0)
    num = 20
    joints = np.tile(robot.DEFAULT_JOINT_POS, (num, 1))
    for hip, knee, _ in KNEE_CHAINS:
        joints[:, hip] += rng.uniform(-0.4, 0.2, num)
        joints[:, knee] += rng.uniform(0.0, 0.5, num)
    delta = rng.uniform(-0.2, 0.3, (num, 2))
    out = perturb_knees(joints, delta)
    for leg, (_, knee, _) in enumerate(KNEE_CHAINS):
        np.testing.assert_allclose(out[:, knee] - joints[:, knee], delta[:, leg], atol=1e-12)
    root_pos, root_quat = np.tile([0.0, 0.0, 0.76], (num, 1)), np.tile([1.0, 0, 0, 0], (num, 1))
    feet = robot.body_indices(robot.FEET_BODIES)
    _, quat_before, _, _ = forward_kinematics(root_pos, root_quat, joints)
    _, quat_after, _, _ = forward_kinematics(root_pos, root_quat, out)
    rel = quat_mul(quat_after[:, feet], quat_conj(quat_before[:, feet]))
    assert np.abs(np.abs(rel[..., 0]) - 1.0).max() < 1e-12  # identical foot orientation
    with pytest.raises(ValueError, match="knee delta"):
        perturb_knees(joints, np.zeros(3))


def test_augment_pipeline_is_deterministic_and_reannotates():
    motion = load_motion(bundled_motion_dir() / "front_kick.npz")
    cfg = AugmentConfig()
    a = augment_motion(motion, cfg, np.random.default_rng(7))
    b = augment_motion(motion, cfg, np.random.default_rng(7))
    np.testing.assert_array_equal(a.body_pos_w, b.body_pos_w)
    assert a.name == "front_kick_aug" and a.num_frames != motion.num_frames
    assert any(s.startswith("augment: retimed") for s in a.preprocessing)
    _, _, _, feet = forward_kinematics(a.body_pos_w[:, 0], a.body_quat_w[:, 0], a.joint_pos)
    assert np.percentile(feet[..., 2].min(axis=(1, 2)), 25) == pytest.approx(0.0, abs=1e-5)
    assert a.contact.sum() > 0 and a.contact.min() == 0.0  # masks recomputed: stance and swing
