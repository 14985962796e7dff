"""Low-quality variants are measurably worse than their clean source clips."""

from __future__ import annotations

import numpy as np
import pytest

from fast_warp import robot
from fast_warp.motions.augment import Kinematics
from fast_warp.motions.format import Motion, load_motion
from fast_warp.motions.lowquality import LowQualityConfig, band_limited_noise, degrade, lowest_sole_point
from fast_warp.motions.synth import bundled_motion_dir


def _skate_speed(m: Motion) -> float:
    """Mean horizontal speed of feet flagged in contact."""
    feet = robot.body_indices(robot.FEET_BODIES)
    speed = np.linalg.norm(np.gradient(m.body_pos_w[:, feet, :2], 1 / m.fps, axis=0), axis=-1)
    return float((speed * m.contact).sum() / max(m.contact.sum(), 1.0))


def _com_cop(m: Motion) -> float:
    return float(np.linalg.norm(m.com_w[:, :2] - m.cop_w[:, :2], axis=1).mean())


def _jerk(m: Motion) -> float:
    return float(np.abs(np.diff(m.joint_pos, 3, axis=0)).mean() * m.fps**3)


@pytest.mark.parametrize("name", ["walk_in_place", "single_leg_balance"])
def test_lowq_clip_is_worse(name):
    clean = load_motion(bundled_motion_dir("stable") / f"{name}.npz")
    bad = load_motion(bundled_motion_dir("lowq") / f"{name}_lowq.npz")
    assert bad.name == f"{name}_lowq" and bad.num_frames == clean.num_frames
    assert _skate_speed(bad) > _skate_speed(clean) + 0.05
    assert _com_cop(bad) > 1.3 * _com_cop(clean)
    assert _jerk(bad) > 3.0 * _jerk(clean)


def _root_kinematics(m: Motion) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    root = robot.body_index(robot.ROOT_BODY)
    return m.body_pos_w[:, root].astype(np.float64), m.body_quat_w[:, root].astype(np.float64), m.joint_pos


@pytest.mark.parametrize("name", ["walk_in_place", "single_leg_balance"])
def test_lowq_clip_stays_trackable(name):
    """Physically consistent and not dominated by noise: no sole below the floor, and the noise adds
    less than 0.1 rad/s to the mean |reference joint velocity| (a policy input; the former 5 Hz /
    0.025 rad jitter added ~0.3 rad/s and the pretrained base failed every clip within 2-31 steps)."""
    clean = load_motion(bundled_motion_dir("stable") / f"{name}.npz")
    bad = load_motion(bundled_motion_dir("lowq") / f"{name}_lowq.npz")
    assert lowest_sole_point(*_root_kinematics(bad)).min() > -1e-4
    assert np.abs(bad.joint_vel).mean() < np.abs(clean.joint_vel).mean() + 0.1


def test_floor_fix_lifts_sinking_references_only():
    kin = Kinematics.from_motion(load_motion(bundled_motion_dir() / "squat.npz"))
    clean_floor = lowest_sole_point(kin.root_pos, kin.root_quat, kin.joint_pos)
    base = dict(height_offset=(-0.05, -0.05), com_push=0.25, joint_jitter=0.0, root_jitter=0.0)
    sunk = degrade(kin, LowQualityConfig(**base, floor_fix=False), np.random.default_rng(1))
    fixed = degrade(kin, LowQualityConfig(**base), np.random.default_rng(1))
    low_sunk = lowest_sole_point(sunk.root_pos, sunk.root_quat, sunk.joint_pos)
    low_fixed = lowest_sole_point(fixed.root_pos, fixed.root_quat, fixed.joint_pos)
    assert low_sunk.min() < -0.05  # the offset plus the CoM tip push a sole into the ground
    assert low_fixed.min() >= min(0.0, clean_floor.min()) - 1e-9
    lift = fixed.root_pos[:, 2] - sunk.root_pos[:, 2]  # only the root height changes, by the penetration
    np.testing.assert_allclose(lift, np.maximum(min(0.0, clean_floor.min()) - low_sunk, 0.0), atol=1e-9)
    np.testing.assert_array_equal(fixed.joint_pos, sunk.joint_pos)
    np.testing.assert_array_equal(fixed.root_pos[:, :2], sunk.root_pos[:, :2])
    floating = degrade(
        kin, LowQualityConfig(**{**base, "height_offset": (0.03, 0.03)}), np.random.default_rng(1)
    )
    assert np.median(lowest_sole_point(floating.root_pos, floating.root_quat, floating.joint_pos)) > 0.02


def test_degrade_is_seeded_and_zero_config_is_identity():
    kin = Kinematics.from_motion(load_motion(bundled_motion_dir() / "front_kick.npz"))
    cfg = LowQualityConfig()
    a, b = degrade(kin, cfg, np.random.default_rng(3)), degrade(kin, cfg, np.random.default_rng(3))
    np.testing.assert_array_equal(a.joint_pos, b.joint_pos)
    zero = LowQualityConfig(0, 0, 0, 5.0, 0, 1.0, 0, 0, 0, 0.5, (0.0, 0.0), 0, 0, 0)
    same = degrade(kin, zero, np.random.default_rng(3))
    np.testing.assert_allclose(same.root_pos, kin.root_pos, atol=1e-6)
    np.testing.assert_allclose(same.joint_pos, kin.joint_pos, atol=1e-6)


def test_band_limited_noise_has_no_high_frequencies():
    noise = band_limited_noise(np.random.default_rng(0), 500, 2, 50.0, 2.0)
    spectrum = np.abs(np.fft.rfft(noise, axis=0))
    assert np.allclose(noise.std(axis=0), 1.0)
    assert spectrum[np.fft.rfftfreq(500, 1 / 50.0) > 2.0].max() < 1e-9
