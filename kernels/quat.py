"""Quaternion helpers in MuJoCo's (w, x, y, z) convention for Warp kernels.

A ``wp.quat`` value ``q`` is read as ``w, x, y, z = q[0], q[1], q[2], q[3]`` (mujoco-warp's
``xquat`` layout). Warp's built-in ``wp.quat_*`` functions assume (x, y, z, w) and must not be
mixed with these. All rotations are active: ``quat_rotate(q, v)`` maps body-frame ``v`` to the
world frame when ``q`` is the body orientation.
"""

from __future__ import annotations

import warp as wp

_EPS = 1.0e-9


@wp.func
def quat_wxyz(w: float, x: float, y: float, z: float) -> wp.quat:
    """Build a wxyz quaternion from its components."""
    return wp.quat(w, x, y, z)


@wp.func
def quat_identity_wxyz() -> wp.quat:
    """The identity rotation (1, 0, 0, 0)."""
    return wp.quat(1.0, 0.0, 0.0, 0.0)


@wp.func
def quat_vec(q: wp.quat) -> wp.vec3:
    """Vector part (x, y, z)."""
    return wp.vec3(q[1], q[2], q[3])


@wp.func
def quat_mul(a: wp.quat, b: wp.quat) -> wp.quat:
    """Hamilton product a ⊗ b (apply b first, then a)."""
    return wp.quat(
        a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
        a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
        a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
        a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    )


@wp.func
def quat_conj(q: wp.quat) -> wp.quat:
    """Conjugate (the inverse for unit quaternions)."""
    return wp.quat(q[0], -q[1], -q[2], -q[3])


@wp.func
def quat_normalize(q: wp.quat) -> wp.quat:
    """Unit quaternion along q; the identity if |q| is ~0."""
    n = wp.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if n < _EPS:
        return wp.quat(1.0, 0.0, 0.0, 0.0)
    s = 1.0 / n
    return wp.quat(q[0] * s, q[1] * s, q[2] * s, q[3] * s)


normalize = quat_normalize  # short alias


@wp.func
def quat_rotate(q: wp.quat, v: wp.vec3) -> wp.vec3:
    """R(q) v for a unit quaternion q."""
    u = wp.vec3(q[1], q[2], q[3])
    t = 2.0 * wp.cross(u, v)
    return v + q[0] * t + wp.cross(u, t)


@wp.func
def quat_rotate_inv(q: wp.quat, v: wp.vec3) -> wp.vec3:
    """R(q)ᵀ v for a unit quaternion q (world → body frame)."""
    u = wp.vec3(-q[1], -q[2], -q[3])
    t = 2.0 * wp.cross(u, v)
    return v + q[0] * t + wp.cross(u, t)


@wp.func
def quat_to_matrix(q: wp.quat) -> wp.mat33:
    """Rotation matrix R(q) of a unit quaternion (columns = body axes in the world frame)."""
    w = q[0]
    x = q[1]
    y = q[2]
    z = q[3]
    return wp.mat33(
        1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y),
        2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x),
        2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y),
    )  # fmt: skip


@wp.func
def quat_log(q: wp.quat) -> wp.vec3:
    """Rotation vector (axis·angle, rad) of unit q along the shortest path: angle in [0, π]."""
    w = q[0]
    v = wp.vec3(q[1], q[2], q[3])
    if w < 0.0:  # q and −q are the same rotation; pick the one with angle ≤ π
        w = -w
        v = -v
    s = wp.length(v)
    if s < 1.0e-7:
        return 2.0 * v / wp.max(w, _EPS)  # first order: angle ≈ 2|v|/w
    angle = 2.0 * wp.atan2(s, w)
    return v * (angle / s)


@wp.func
def quat_from_axis_angle(axis: wp.vec3, angle: float) -> wp.quat:
    """Rotation by ``angle`` (rad) about ``axis`` (any nonzero length; normalised here)."""
    n = wp.length(axis)
    if n < _EPS:
        return wp.quat(1.0, 0.0, 0.0, 0.0)
    s = wp.sin(0.5 * angle) / n
    return wp.quat(wp.cos(0.5 * angle), axis[0] * s, axis[1] * s, axis[2] * s)


@wp.func
def quat_exp(r: wp.vec3) -> wp.quat:
    """Quaternion of rotation vector r (inverse of quat_log)."""
    angle = wp.length(r)
    if angle < 1.0e-7:
        return quat_normalize(wp.quat(1.0, 0.5 * r[0], 0.5 * r[1], 0.5 * r[2]))
    return quat_from_axis_angle(r, angle)


@wp.func
def quat_yaw(q: wp.quat) -> float:
    """Heading angle (rad, about world z) of the rotation: atan2 of the rotated x axis."""
    w = q[0]
    x = q[1]
    y = q[2]
    z = q[3]
    return wp.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


@wp.func
def yaw_quat(q: wp.quat) -> wp.quat:
    """Heading-only part of q: rotation about world z by quat_yaw(q)."""
    h = 0.5 * quat_yaw(q)
    return wp.quat(wp.cos(h), 0.0, 0.0, wp.sin(h))


@wp.func
def quat_slerp(a: wp.quat, b: wp.quat, t: float) -> wp.quat:
    """Spherical interpolation a → b at t ∈ [0, 1] along the shortest arc (unit inputs)."""
    d = a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]
    bb = b
    if d < 0.0:
        d = -d
        bb = wp.quat(-b[0], -b[1], -b[2], -b[3])
    wa = 1.0 - t
    wb = t
    if d < 0.9995:
        theta = wp.acos(d)
        st = wp.sin(theta)
        wa = wp.sin((1.0 - t) * theta) / st
        wb = wp.sin(t * theta) / st
    # nearly parallel: plain lerp, normalised below
    return quat_normalize(
        wp.quat(
            wa * a[0] + wb * bb[0], wa * a[1] + wb * bb[1], wa * a[2] + wb * bb[2], wa * a[3] + wb * bb[3]
        )
    )


@wp.func
def projected_gravity(q: wp.quat) -> wp.vec3:
    """Unit gravity direction (0, 0, −1) expressed in the frame of orientation q."""
    return quat_rotate_inv(q, wp.vec3(0.0, 0.0, -1.0))


__all__ = [
    "normalize",
    "projected_gravity",
    "quat_conj",
    "quat_exp",
    "quat_from_axis_angle",
    "quat_identity_wxyz",
    "quat_log",
    "quat_mul",
    "quat_normalize",
    "quat_rotate",
    "quat_rotate_inv",
    "quat_slerp",
    "quat_to_matrix",
    "quat_vec",
    "quat_wxyz",
    "quat_yaw",
    "yaw_quat",
]
