"""Low-quality variants are measurably worse than their clean source clips."""

from __future__ import annotations

import numpy as np
import pytest

from fast_warp import robot
from fast_warp.motions.augment import Kinematics
from fast_warp.motions.format import Motion, load_motion
from fast_warp.motions.lowquality import LowQualityConfig, band_limited_noise, degrade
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
