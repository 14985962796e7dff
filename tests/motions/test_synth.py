"""Procedural clips: determinism, balance, planted feet, limits, shipped data regenerated."""

from __future__ import annotations

import numpy as np
import pytest

from fast_warp import robot
from fast_warp.motions.annotate import forward_kinematics
from fast_warp.motions.augment import joint_limits
from fast_warp.motions.format import ARRAY_FIELDS, load_motion
from fast_warp.motions.synth import CLIPS, bundled_motion_dir, generate_kinematics, main

CLIP = "front_kick"  # short, single support and a lifted leg: the hardest balance case


def _inside_convex_hull(points: np.ndarray, p: np.ndarray, tol: float = 1e-9) -> bool:
    """Monotone-chain hull of 2D points, then p left of (or on) every counter-clockwise edge."""
    pts = sorted(map(tuple, points))

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower, upper = [], []
    for q in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], q) <= 0:
            lower.pop()
        lower.append(q)
    for q in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], q) <= 0:
            upper.pop()
        upper.append(q)
    hull = lower[:-1] + upper[:-1]
    return len(hull) >= 3 and all(
        cross(hull[i], hull[(i + 1) % len(hull)], p) >= -tol for i in range(len(hull))
    )


@pytest.fixture(scope="module")
def kin():
    return generate_kinematics(CLIP)


def test_same_seed_same_clip_other_seed_differs(kin):
    again = generate_kinematics(CLIP)
    np.testing.assert_array_equal(kin.joint_pos, again.joint_pos)
    np.testing.assert_array_equal(kin.root_pos, again.root_pos)
    other = generate_kinematics(CLIP, seed=1)
    assert other.joint_pos.shape != kin.joint_pos.shape or not np.allclose(other.joint_pos, kin.joint_pos)


def test_com_over_support_and_feet_planted(kin):
    motion = load_motion(bundled_motion_dir() / f"{CLIP}.npz")
    _, _, com, foot_points = forward_kinematics(kin.root_pos, kin.root_quat, kin.joint_pos)
    assert motion.contact.min(axis=0).min() == 0.0, "the clip should contain single support"
    inside = [
        _inside_convex_hull(foot_points[t][motion.contact[t] > 0].reshape(-1, 3)[:, :2], com[t, :2])
        for t in range(kin.num_frames)
    ]
    assert np.mean(inside) >= 0.95
    # Stance = foot flat on the ground; the foot must not move while there.
    low = foot_points[..., 2].max(axis=-1) < 1e-3  # all sole points down
    feet = robot.body_indices(robot.FEET_BODIES)
    for k in range(2):
        pos = motion.body_pos_w[:, feet[k], :2]
        edges = np.flatnonzero(np.diff(np.r_[0, low[:, k].astype(int), 0]))
        for a, b in zip(edges[::2], edges[1::2], strict=True):
            drift = np.linalg.norm(pos[a:b] - pos[a], axis=1).max()
            assert drift < 0.01, f"foot {k} slides {drift:.4f} m in stance frames {a}..{b}"
    assert abs(foot_points[..., 2].min()) < 1e-4  # soles on the floor, not in it


def test_limits_smoothness_and_default_start(kin):
    lo, hi = joint_limits()
    assert np.all(kin.joint_pos >= lo - 1e-9) and np.all(kin.joint_pos <= hi + 1e-9)
    for frame in (0, -1):
        assert np.abs(kin.joint_pos[frame] - robot.DEFAULT_JOINT_POS).max() < 0.1
    assert abs(kin.root_pos[0, 2] - robot.DEFAULT_ROOT_HEIGHT) < 0.01
    accel = np.diff(kin.joint_pos, 2, axis=0) * 50.0**2
    assert np.abs(accel).max() < 200.0  # rad/s², no jumps


def test_shipped_clip_regenerates(tmp_path):
    # Bit for bit on the CPU that made the files; on another, numpy's SIMD sin/cos/exp may differ in the
    # last bit (seen on an AMD EPYC), which can flip one float32 rounding of a stored array: hence a
    # tolerance of one float32 ulp (rtol 1e-6) above 1e-9, far below any motion signal.
    main(["--out", str(tmp_path), "--only", CLIP])
    for kind, name in (("stable", CLIP), ("lowq", f"{CLIP}_lowq")):
        shipped = load_motion(bundled_motion_dir(kind) / f"{name}.npz")
        fresh = load_motion(tmp_path / kind / f"{name}.npz")
        for field in ARRAY_FIELDS:
            a, b = getattr(fresh, field), getattr(shipped, field)
            assert a.shape == b.shape and a.dtype == b.dtype, field
            np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-9, err_msg=field)
        assert fresh.meta() == shipped.meta()


def test_bundled_dataset_complete_and_bad_input_rejected():
    for kind, suffix in (("stable", ""), ("lowq", "_lowq")):
        names = sorted(p.stem for p in bundled_motion_dir(kind).glob("*.npz"))
        assert names == sorted(n + suffix for n in CLIPS)
    with pytest.raises(ValueError, match="kind"):
        bundled_motion_dir("clean")
    with pytest.raises(ValueError, match="unknown clip"):
        generate_kinematics("moonwalk")
