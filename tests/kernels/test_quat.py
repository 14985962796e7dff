"""wxyz quaternion @wp.funcs against float64 NumPy references, plus MuJoCo's own quaternion routines."""

from __future__ import annotations

import mujoco
import numpy as np
import warp as wp

from fast_warp.kernels import quat as Q

from .conftest import (
    np_quat_conj,
    np_quat_mul,
    np_quat_rotate,
    np_quat_rotate_inv,
    np_quat_to_matrix,
    np_rotvec_from_matrix,
    np_yaw_quat,
    random_quats,
)


@wp.kernel
def _eval_kernel(
    a: wp.array(dtype=wp.quat),
    b: wp.array(dtype=wp.quat),
    v: wp.array(dtype=wp.vec3),
    t: wp.array(dtype=float),
    mul: wp.array(dtype=wp.quat),
    conj: wp.array(dtype=wp.quat),
    rot: wp.array(dtype=wp.vec3),
    rot_inv: wp.array(dtype=wp.vec3),
    mat: wp.array(dtype=wp.mat33),
    log: wp.array(dtype=wp.vec3),
    yaw: wp.array(dtype=wp.quat),
    axang: wp.array(dtype=wp.quat),
    expq: wp.array(dtype=wp.quat),
    slerp: wp.array(dtype=wp.quat),
    norm: wp.array(dtype=wp.quat),
    grav: wp.array(dtype=wp.vec3),
):
    i = wp.tid()
    mul[i] = Q.quat_mul(a[i], b[i])
    conj[i] = Q.quat_conj(a[i])
    rot[i] = Q.quat_rotate(a[i], v[i])
    rot_inv[i] = Q.quat_rotate_inv(a[i], v[i])
    mat[i] = Q.quat_to_matrix(a[i])
    log[i] = Q.quat_log(a[i])
    yaw[i] = Q.yaw_quat(a[i])
    axang[i] = Q.quat_from_axis_angle(v[i], t[i])
    expq[i] = Q.quat_exp(Q.quat_log(a[i]))
    slerp[i] = Q.quat_slerp(a[i], b[i], t[i] / 6.0)
    s = 0.5 + t[i]
    norm[i] = Q.normalize(wp.quat(s * b[i][0], s * b[i][1], s * b[i][2], s * b[i][3]))
    grav[i] = Q.projected_gravity(a[i])


def _run(a, b, v, t):
    n = len(a)
    ins = [
        wp.array(a, dtype=wp.quat, device="cpu"),
        wp.array(b, dtype=wp.quat, device="cpu"),
        wp.array(v, dtype=wp.vec3, device="cpu"),
        wp.array(t, dtype=float, device="cpu"),
    ]
    kinds = [wp.quat, wp.quat, wp.vec3, wp.vec3, wp.mat33, wp.vec3, wp.quat, wp.quat, wp.quat, wp.quat]
    kinds += [wp.quat, wp.vec3]
    outs = [wp.zeros(n, dtype=k, device="cpu") for k in kinds]
    wp.launch(_eval_kernel, dim=n, inputs=ins + outs, device="cpu")
    names = ["mul", "conj", "rot", "rot_inv", "mat", "log", "yaw", "axang", "exp", "slerp", "norm", "grav"]
    return {k: o.numpy().astype(np.float64) for k, o in zip(names, outs, strict=True)}


def _same_rotation(p, q, atol):
    """q and −q are the same rotation."""
    d = np.minimum(np.abs(p - q).max(-1), np.abs(p + q).max(-1))
    np.testing.assert_array_less(d, atol)


def test_quat_funcs_match_numpy(rng):
    n = 256
    a, b = random_quats(rng, n), random_quats(rng, n)
    a[:8] = [1, 0, 0, 0]  # identity and tiny rotations exercise the small-angle branches
    a[8:16] = np.array([1.0, 1e-5, -2e-5, 3e-6]) / np.linalg.norm([1.0, 1e-5, -2e-5, 3e-6])
    a[16:24] = -a[16:24] * np.sign(a[16:24, :1])  # w < 0 representatives
    b[24:32] = a[24:32] + 1e-6 * rng.normal(size=(8, 4))  # nearly-parallel slerp
    b[24:32] /= np.linalg.norm(b[24:32], axis=1, keepdims=True)
    v = rng.normal(size=(n, 3))
    t = rng.uniform(0.0, 6.0, size=n)
    out = _run(a, b, v, t)

    np.testing.assert_allclose(out["mul"], np_quat_mul(a, b), atol=1e-6)
    np.testing.assert_allclose(out["conj"], np_quat_conj(a), atol=1e-7)
    np.testing.assert_allclose(out["rot"], np_quat_rotate(a, v), atol=1e-5)
    np.testing.assert_allclose(out["rot_inv"], np_quat_rotate_inv(a, v), atol=1e-5)
    np.testing.assert_allclose(out["mat"], np_quat_to_matrix(a), atol=1e-6)
    np.testing.assert_allclose(out["grav"], np_quat_rotate_inv(a, np.tile([0, 0, -1.0], (n, 1))), atol=1e-6)

    # log: same rotation as the matrix, angle ≤ π
    rv = np_rotvec_from_matrix(np_quat_to_matrix(a))
    np.testing.assert_allclose(out["log"], rv, atol=2e-5)
    assert (np.linalg.norm(out["log"], axis=1) <= np.pi + 1e-5).all()
    _same_rotation(out["exp"], a, 1e-5)

    _same_rotation(out["yaw"], np_yaw_quat(a), 1e-5)
    # the yaw quaternion only turns about z, and the rest of a is a tilt (its x axis has no heading)
    assert np.abs(out["yaw"][:, 1:3]).max() == 0.0
    tilt = np_quat_mul(np_quat_conj(out["yaw"]), a)
    x_axis = np_quat_rotate(tilt, np.tile([1.0, 0, 0], (n, 1)))
    np.testing.assert_allclose(x_axis[:, 1], 0.0, atol=1e-5)

    axis = v / np.linalg.norm(v, axis=1, keepdims=True)
    ref = np.concatenate([np.cos(t / 2)[:, None], axis * np.sin(t / 2)[:, None]], 1)
    np.testing.assert_allclose(out["axang"], ref, atol=1e-6)

    np.testing.assert_allclose(out["norm"], b, atol=1e-6)


def test_slerp_matches_mujoco_integration(rng):
    """slerp(a, b, s) = a ⊗ exp(s · log(a⁻¹ b)), checked against mujoco.mju_* in float64."""
    n = 64
    a, b = random_quats(rng, n), random_quats(rng, n)
    t = rng.uniform(0.0, 6.0, size=n)
    out = _run(a, b, rng.normal(size=(n, 3)), t)
    for i in range(n):
        s = t[i] / 6.0
        rel = np.zeros(4)
        mujoco.mju_mulQuat(rel, np_quat_conj(a[i]), b[i])
        if rel[0] < 0:
            rel = -rel
        vel = np.zeros(3)
        mujoco.mju_quat2Vel(vel, rel, 1.0)  # rotation vector of rel
        q = a[i].copy()
        mujoco.mju_quatIntegrate(q, vel, s)
        _same_rotation(out["slerp"][i], q, 2e-5)


def test_mul_and_rotate_match_mujoco(rng):
    n = 16
    a, b, v = random_quats(rng, n), random_quats(rng, n), rng.normal(size=(n, 3))
    out = _run(a, b, v, np.ones(n))
    res, vec = np.zeros(4), np.zeros(3)
    for i in range(n):
        mujoco.mju_mulQuat(res, a[i], b[i])
        np.testing.assert_allclose(out["mul"][i], res, atol=1e-6)
        mujoco.mju_rotVecQuat(vec, v[i], a[i])
        np.testing.assert_allclose(out["rot"][i], vec, atol=1e-5)
