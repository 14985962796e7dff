"""Reference lookup and anchor-relative targets vs a float64 NumPy/SciPy reference on random motions."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import torch
import warp as wp
from scipy.spatial.transform import Rotation, Slerp

from fast_warp import robot
from fast_warp.kernels.reference import ReferenceState, lookup_reference

from .conftest import np_quat_conj, np_quat_mul, np_quat_rotate, np_quat_rotate_inv, np_yaw_quat, random_quats

DEV = "cpu"
LERPED = (
    "joint_pos",
    "joint_vel",
    "body_pos_w",
    "body_lin_vel_w",
    "body_ang_vel_w",
    "com_w",
    "cop_w",
    "contact",
)
NJ, NB, A = robot.NUM_JOINTS, robot.NUM_BODIES, robot.body_index(robot.ANCHOR_BODY)


def _random_motion(rng, lengths):
    f = int(sum(lengths))
    host = dict(
        joint_pos=rng.normal(size=(f, NJ)), joint_vel=rng.normal(size=(f, NJ)),
        body_pos_w=rng.normal(size=(f, NB, 3)), body_quat_w=random_quats(rng, f * NB).reshape(f, NB, 4),
        body_lin_vel_w=rng.normal(size=(f, NB, 3)), body_ang_vel_w=rng.normal(size=(f, NB, 3)),
        com_w=rng.normal(size=(f, 3)), cop_w=rng.normal(size=(f, 3)),
        contact=rng.integers(0, 2, size=(f, 2)).astype(float),
        clip_start=np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int32),
        clip_length=np.array(lengths, np.int32),
    )  # fmt: skip
    host = {k: v.astype(np.float32) if v.dtype == np.float64 else v for k, v in host.items()}
    types = dict(body_pos_w=wp.vec3, body_quat_w=wp.quat, body_lin_vel_w=wp.vec3, body_ang_vel_w=wp.vec3)
    types.update(com_w=wp.vec3, cop_w=wp.vec3, clip_start=wp.int32, clip_length=wp.int32)
    dev = {k: wp.array(v, dtype=types.get(k, wp.float32), device=DEV) for k, v in host.items()}
    return SimpleNamespace(fps=50.0, **dev), {k: v.astype(np.float64) for k, v in host.items()}, 50.0


def _np_lookup(h, fps, clip, t, origin, xpos, xquat):
    """float64 reference: clamp, lerp, SciPy slerp, and the relative targets."""
    n = len(clip)
    out = {k: [] for k in ("joint_pos", "joint_vel", "body_pos_w", "body_quat_w", "body_lin_vel_w")}
    out.update({k: [] for k in ("body_ang_vel_w", "com_w", "cop_w", "contact")})
    for w in range(n):
        s0, length = int(h["clip_start"][clip[w]]), int(h["clip_length"][clip[w]])
        s = np.clip(t[w] * fps, 0.0, length - 1)
        i0 = min(int(np.floor(s)), length - 1)
        i1 = min(i0 + 1, length - 1)
        a = s - i0
        for k in (
            "joint_pos",
            "joint_vel",
            "body_pos_w",
            "body_lin_vel_w",
            "body_ang_vel_w",
            "com_w",
            "cop_w",
        ):
            out[k].append((1 - a) * h[k][s0 + i0] + a * h[k][s0 + i1])
        out["contact"].append((1 - a) * h["contact"][s0 + i0] + a * h["contact"][s0 + i1])
        q = []
        for b in range(NB):
            pair = h["body_quat_w"][[s0 + i0, s0 + i1], b][:, [1, 2, 3, 0]]
            r = Slerp([0.0, 1.0], Rotation.from_quat(pair))([a])[0].as_quat()
            q.append(r[[3, 0, 1, 2]])
        out["body_quat_w"].append(np.array(q))
    out = {k: np.array(v) for k, v in out.items()}
    for k in ("body_pos_w", "com_w", "cop_w"):
        out[k] = out[k] + (origin[:, None] if out[k].ndim == 3 else origin)
    pa, qa = xpos[:, A + 1], xquat[:, A + 1]
    rpa, rqa = out["body_pos_w"][:, A], out["body_quat_w"][:, A]
    dq = np_yaw_quat(np_quat_mul(qa, np_quat_conj(rqa)))
    dp = pa.copy()
    dp[:, 2] = rpa[:, 2]
    rel = out["body_pos_w"] - rpa[:, None]
    out["body_pos_relative_w"] = dp[:, None] + np_quat_rotate(np.repeat(dq[:, None], NB, 1), rel)
    out["body_quat_relative_w"] = np_quat_mul(np.repeat(dq[:, None], NB, 1), out["body_quat_w"])
    out["yaw_delta"] = dq
    out["anchor_pos_b"] = np_quat_rotate_inv(qa, rpa - pa)
    out["anchor_quat_b"] = np_quat_mul(np_quat_conj(qa), rqa)
    return out


def _assert_same_rotation(actual, desired, atol, name):
    d = np.minimum(np.abs(actual - desired).max(-1), np.abs(actual + desired).max(-1))
    assert d.max() < atol, f"{name}: max quaternion difference {d.max()}"


def test_lookup_matches_numpy(rng):
    lengths = [1, 7, 23]
    lib, h, fps = _random_motion(rng, lengths)
    n = 8
    clip = rng.integers(0, len(lengths), size=n).astype(np.int32)
    dur = (np.array(lengths)[clip] - 1) / fps
    t = rng.uniform(-0.05, dur + 0.05)
    t[0], t[1] = -1.0, dur[1] + 10.0  # clamped at both ends
    t[2] = np.round(dur[2] * fps / 2) / fps  # exactly on a frame
    origin = rng.normal(size=(n, 3)) * [5.0, 5.0, 0.0]
    xpos = rng.normal(size=(n, 31, 3))
    xquat = random_quats(rng, n * 31).reshape(n, 31, 4)
    out = ReferenceState.zeros(n, DEV)
    wa = lambda x, dt: wp.array(x, dtype=dt, device=DEV)  # noqa: E731
    lookup_reference(
        lib, wa(clip, wp.int32), wa(t.astype(np.float32), float), wa(origin, wp.vec3), wa(xpos, wp.vec3),
        wa(xquat, wp.quat), out,
    )  # fmt: skip
    ref = _np_lookup(h, fps, clip, t.astype(np.float32).astype(np.float64), origin, xpos, xquat)
    for k, v in ref.items():
        got = getattr(out, k).numpy().astype(np.float64)
        if "quat" in k or k == "yaw_delta":
            _assert_same_rotation(got, v, 2e-5, k)
        else:
            # body_pos_relative_w rotates lever arms of up to ~10 m (random poses) by the float32 yaw
            # delta, whose own tolerance is 2e-5: 5e-5 alone failed at 8e-5 (seed 1473287258).
            atol = 2e-4 if k == "body_pos_relative_w" else 5e-5
            np.testing.assert_allclose(got, v, atol=atol, err_msg=k)


def test_relative_targets_on_aligned_robot(rng):
    """A robot standing exactly on the reference pose (any heading offset) gets its own pose back."""
    lib, h, fps = _random_motion(rng, [5])
    n = 4
    clip = np.zeros(n, np.int32)
    t = np.array([0.0, 0.02, 0.04, 0.06], np.float32)
    frames = h["body_pos_w"][:4], h["body_quat_w"][:4]
    yaw = rng.uniform(-np.pi, np.pi, size=n)
    qz = np.stack([np.cos(yaw / 2), 0 * yaw, 0 * yaw, np.sin(yaw / 2)], -1)
    shift = rng.normal(size=(n, 3)) * [3.0, 3.0, 0.0]
    xpos = np.zeros((n, 31, 3))
    xquat = np.zeros((n, 31, 4))
    xpos[:, 1:] = np_quat_rotate(np.repeat(qz[:, None], NB, 1), frames[0]) + shift[:, None]
    xquat[:, 1:] = np_quat_mul(np.repeat(qz[:, None], NB, 1), frames[1])
    out = ReferenceState.zeros(n, DEV)
    wa = lambda x, dt: wp.array(x, dtype=dt, device=DEV)  # noqa: E731
    lookup_reference(
        lib, wa(clip, wp.int32), wa(t, float), wa(np.zeros((n, 3)), wp.vec3), wa(xpos, wp.vec3),
        wa(xquat, wp.quat), out,
    )  # fmt: skip
    np.testing.assert_allclose(out.body_pos_relative_w.numpy(), xpos[:, 1:], atol=1e-4)
    _assert_same_rotation(out.body_quat_relative_w.numpy(), xquat[:, 1:], 1e-4, "body_quat_relative_w")
    _assert_same_rotation(out.yaw_delta.numpy(), qz, 1e-4, "yaw_delta")


def test_masked_lookup_writes_only_masked_worlds(rng):
    """With a mask, masked rows equal the unmasked lookup's and every other row keeps its bits."""
    lengths = [4, 9]
    lib, _, _ = _random_motion(rng, lengths)
    n = 6
    wa = lambda x, dt: wp.array(x, dtype=dt, device=DEV)  # noqa: E731
    args = (
        lib, wa(rng.integers(0, 2, size=n).astype(np.int32), wp.int32),
        wa(rng.uniform(0.0, 0.1, size=n).astype(np.float32), float), wa(rng.normal(size=(n, 3)), wp.vec3),
        wa(rng.normal(size=(n, 31, 3)), wp.vec3), wa(random_quats(rng, n * 31).reshape(n, 31, 4), wp.quat),
    )  # fmt: skip
    full, masked = ReferenceState.zeros(n, DEV), ReferenceState.zeros(n, DEV)
    for a in full.torch().values():
        a.copy_(torch.as_tensor(rng.normal(size=tuple(a.shape)), dtype=a.dtype))
    before = {k: v.clone() for k, v in full.torch().items()}
    for k, v in masked.torch().items():
        v.copy_(before[k])
    keep = np.array([1, 0, 0, 1, 0, 1], bool)
    lookup_reference(*args, full)
    lookup_reference(*args, masked, mask=wp.array(keep, dtype=wp.bool, device=DEV))
    got, want = masked.torch(), full.torch()
    for k in got:
        assert torch.equal(got[k][keep], want[k][keep]), k
        assert torch.equal(got[k][~keep], before[k][~keep]), k
