"""Domain randomisation kernels: ranges and moments, reset masks, push cadence, reset-state writer."""

from __future__ import annotations

import mujoco_warp as mjw
import numpy as np
import pytest
import warp as wp

from fast_warp import robot
from fast_warp.kernels.randomization import (
    COUNTER_MAX,
    DomainRandomizer,
    RandomizationConfig,
    advance_counter,
    make_counter,
    restitution_to_damping_ratio,
)
from fast_warp.sim.batched import RANDOMISED_MODEL_FIELDS
from fast_warp.sim.scene import FOOT_GEOM_RE, build_model, geom_ids

DEV = "cpu"


@pytest.fixture(scope="module")
def mjm():
    return build_model()


def _model(mjm, n):
    with wp.ScopedDevice(DEV):
        return mjw.put_model(mjm, batch_sizes={f: n for f in RANDOMISED_MODEL_FIELDS})


def _randomizer(mjm, n, cfg=None):
    torso = robot.body_index(robot.ANCHOR_BODY) + 1
    return DomainRandomizer(n, geom_ids(mjm, FOOT_GEOM_RE), mjm.body_ipos[torso], mjm.jnt_range[1:], cfg, DEV)


def _mask(x) -> wp.array:
    return wp.array(np.asarray(x, bool), dtype=wp.bool, device=DEV)


def _check_uniform(x, lo, hi, name):
    """Samples in [lo, hi] with mean and variance of U[lo, hi] (4.5σ bounds)."""
    x = np.asarray(x, np.float64).ravel()
    n, mean, var = x.size, (lo + hi) / 2, (hi - lo) ** 2 / 12
    assert x.min() >= lo - 1e-6 and x.max() <= hi + 1e-6, name
    assert abs(x.mean() - mean) < 4.5 * np.sqrt(var / n) + 1e-7, name
    # Var of the sample variance of a uniform: (μ4 − σ⁴)/n with μ4 = 9σ⁴/5.
    assert abs(x.var() - var) < 4.5 * np.sqrt(0.8 * var**2 / n) + 1e-9, name


def test_restitution_map():
    e = np.random.default_rng().uniform(1e-4, 0.99, 100)
    z = restitution_to_damping_ratio(e)
    # Round trip through the damped-oscillator bounce e = exp(−ζπ/√(1−ζ²)).
    np.testing.assert_allclose(np.exp(-z * np.pi / np.sqrt(1 - z**2)), e, rtol=1e-10)
    assert restitution_to_damping_ratio(0.0) == 1.0


@pytest.mark.parametrize("mode", ["min", "static", "dynamic"])
def test_contact_randomization(mjm, mode):
    n = 4000
    model = _model(mjm, n)
    cfg = RandomizationConfig(friction_mode=mode, seed=int(np.random.default_rng().integers(1 << 30)))
    dr = _randomizer(mjm, n, cfg)
    mask = np.random.default_rng().uniform(size=n) < 0.7
    f0, s0 = model.geom_friction.numpy().copy(), model.geom_solref.numpy().copy()
    dr.randomize_contacts(_mask(mask), model.geom_friction, model.geom_solref)
    f, s = model.geom_friction.numpy(), model.geom_solref.numpy()
    feet = geom_ids(mjm, FOOT_GEOM_RE)
    other = np.setdiff1d(np.arange(mjm.ngeom), feet)
    np.testing.assert_array_equal(f[~mask], f0[~mask])  # unmasked worlds untouched
    np.testing.assert_array_equal(s[~mask], s0[~mask])
    np.testing.assert_array_equal(f[:, other], f0[:, other])  # non-foot geoms untouched
    np.testing.assert_array_equal(f[:, feet, 1:], f0[:, feet, 1:])  # torsional/rolling kept
    np.testing.assert_array_equal(s[:, feet, 0], s0[:, feet, 0])  # time constant kept
    mu = f[mask][:, feet, 0]
    assert np.all(mu == mu[:, :1])  # one coefficient per world
    mu = mu[:, 0].astype(np.float64)
    if mode == "static":
        _check_uniform(mu, 0.3, 1.6, "mu_s")
    elif mode == "dynamic":
        _check_uniform(mu, 0.3, 1.2, "mu_d")
    else:  # min of independent U[0.3,1.6], U[0.3,1.2]: P(mu > x) = (1.6−x)/1.3 · (1.2−x)/0.9
        for x in (0.5, 0.8, 1.0):
            p = (1.6 - x) / 1.3 * (1.2 - x) / 0.9
            assert abs((mu > x).mean() - p) < 4.5 * np.sqrt(p * (1 - p) / mu.size)
    zeta = s[mask][:, feet, 1].astype(np.float64)
    assert np.all(zeta == zeta[:, :1])
    # ζ is a monotone map of e ~ U[0, 0.5]: e recovered from ζ must be uniform.
    z = np.clip(zeta[:, 0], 1e-9, 1 - 1e-12)
    e = np.exp(-z * np.pi / np.sqrt(1 - z**2))
    _check_uniform(e, 0.0, 0.5, "restitution")
    assert zeta.min() >= restitution_to_damping_ratio(0.5) - 1e-6


def test_com_and_default_joint_offsets(mjm):
    n = 3000
    model = _model(mjm, n)
    dr = _randomizer(mjm, n, RandomizationConfig(seed=5))
    rng = np.random.default_rng()
    mask = rng.uniform(size=n) < 0.5
    ipos0 = model.body_ipos.numpy().copy()
    dr.randomize_com(_mask(mask), model.body_ipos)
    ipos = model.body_ipos.numpy()
    torso = robot.body_index(robot.ANCHOR_BODY) + 1
    np.testing.assert_array_equal(ipos[~mask], ipos0[~mask])
    np.testing.assert_array_equal(np.delete(ipos, torso, axis=1), np.delete(ipos0, torso, axis=1))
    d = ipos[mask, torso].astype(np.float64) - mjm.body_ipos[torso]
    for k, (lo, hi) in enumerate(RandomizationConfig().torso_com_offset):
        _check_uniform(d[:, k], lo, hi, f"com{k}")
    assert abs(np.corrcoef(d[:, 0], d[:, 1])[0, 1]) < 0.1  # independent components

    djp = wp.array(np.full((n, 29), 7.0, np.float32), dtype=float, device=DEV)
    dr.randomize_default_joint_pos(_mask(mask), djp)
    got = djp.numpy().astype(np.float64)
    np.testing.assert_array_equal(got[~mask], 7.0)
    _check_uniform(got[mask] - robot.DEFAULT_JOINT_POS, -0.01, 0.01, "joint offsets")


def test_push_cadence_and_kick(mjm):
    n, dt, steps = 400, 0.02, 500
    cfg = RandomizationConfig(seed=9)
    dr = _randomizer(mjm, n, cfg)
    rng = np.random.default_rng()
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    qpos = np.zeros((n, 36), np.float32)
    qpos[:, 3:7] = q
    qpos_w = wp.array(qpos, dtype=float, device=DEV)
    qvel_w = wp.zeros((n, 35), dtype=float, device=DEV)
    dr.arm_pushes(_mask(np.ones(n)))
    _check_uniform(dr.push_timer.numpy(), 1.0, 3.0, "timer")
    fires, kicks = [], []
    for k in range(steps):
        before = qvel_w.numpy().astype(np.float64)
        dr.push(qpos_w, qvel_w, dt)
        p = dr.pushed.numpy().astype(bool)
        delta = qvel_w.numpy().astype(np.float64) - before
        assert np.all(delta[~p] == 0.0)
        fires.extend((w, k) for w in np.nonzero(p)[0])
        kicks.append(delta[p])
    kicks = np.concatenate(kicks)
    assert np.all(kicks[:, 6:] == 0.0)
    # The angular kick is world-frame: rotate the body-frame qvel[3:6] change back with R(q).
    w_idx = np.array([w for w, _ in fires])
    w0, x, y, z = q[w_idx].T
    r = np.stack(
        [1 - 2 * (y * y + z * z), 2 * (x * y - w0 * z), 2 * (x * z + w0 * y),
         2 * (x * y + w0 * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w0 * x),
         2 * (x * z - w0 * y), 2 * (y * z + w0 * x), 1 - 2 * (x * x + y * y)], -1,
    ).reshape(-1, 3, 3)  # fmt: skip
    ang_world = np.einsum("nij,nj->ni", r, kicks[:, 3:6])
    for k, (lo, hi) in enumerate(cfg.push_lin_vel):
        _check_uniform(kicks[:, k], lo, hi, f"push v{k}")
    for k, (lo, hi) in enumerate(cfg.push_ang_vel):
        _check_uniform(ang_world[:, k], lo, hi, f"push w{k}")
    # Intervals between consecutive pushes of a world lie in [1, 3] s (to one step) with mean 2 s.
    gaps = []
    for w in range(n):
        ks = np.array([k for ww, k in fires if ww == w])
        assert ks.size >= 2  # 10 s of pushes every 1–3 s
        gaps.append(np.diff(ks) * dt)
    gaps = np.concatenate(gaps)
    assert gaps.min() >= 1.0 - dt - 1e-6 and gaps.max() <= 3.0 + dt + 1e-6
    assert abs(gaps.mean() - 2.0) < 4.5 * np.sqrt((4 / 12) / gaps.size) + dt / 2
    # Disabled pushes never fire.
    off = _randomizer(mjm, n, RandomizationConfig(pushes=False))
    v = wp.zeros((n, 35), dtype=float, device=DEV)
    for _ in range(200):
        off.push(qpos_w, v, dt)
    assert np.all(v.numpy() == 0.0) and np.all(off.pushed.numpy() == 0)


def _reference_state(rng, n, mjm):
    nb = robot.NUM_BODIES
    q = rng.normal(size=(n, nb, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    lo, hi = mjm.jnt_range[1:, 0], mjm.jnt_range[1:, 1]
    ref = {
        "ref_body_pos": rng.normal(size=(n, nb, 3)),
        "ref_body_quat": q,
        "ref_body_lin_vel": rng.normal(size=(n, nb, 3)),
        "ref_body_ang_vel": rng.normal(size=(n, nb, 3)),
        "ref_joint_pos": lo + (hi - lo) * rng.uniform(0.1, 0.9, size=(n, 29)),
        "ref_joint_vel": rng.normal(size=(n, 29)),
    }
    dt = {"ref_body_quat": wp.quat}
    wa = {
        k: wp.array(v.astype(np.float32), dtype=dt.get(k, wp.vec3 if v.ndim == 3 else float), device=DEV)
        for k, v in ref.items()
    }
    return ref, wa


def _quat_to_matrix(q):
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
         2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
         2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1,
    ).reshape(q.shape[:-1] + (3, 3))  # fmt: skip


def test_reset_state_exact_without_noise(mjm):
    n = 64
    rng = np.random.default_rng()
    ref, wa = _reference_state(rng, n, mjm)
    dr = _randomizer(mjm, n)
    mask = rng.uniform(size=n) < 0.5
    qpos0 = rng.normal(size=(n, 36)).astype(np.float32)
    qvel0 = rng.normal(size=(n, 35)).astype(np.float32)
    qpos, qvel = wp.array(qpos0, dtype=float, device=DEV), wp.array(qvel0, dtype=float, device=DEV)
    dr.reset_state(_mask(mask), *wa.values(), qpos, qvel, noise=False)
    p, v = qpos.numpy().astype(np.float64), qvel.numpy().astype(np.float64)
    np.testing.assert_array_equal(p[~mask], qpos0[~mask])
    np.testing.assert_array_equal(v[~mask], qvel0[~mask])
    m = mask
    np.testing.assert_allclose(p[m, 0:3], ref["ref_body_pos"][m, 0], atol=1e-6)
    qr = ref["ref_body_quat"][m, 0]
    np.testing.assert_allclose(p[m, 3:7], qr, atol=2e-6)
    np.testing.assert_allclose(p[m, 7:], ref["ref_joint_pos"][m], atol=1e-6)
    np.testing.assert_allclose(v[m, 0:3], ref["ref_body_lin_vel"][m, 0], atol=1e-6)
    ang_body = np.einsum("nji,nj->ni", _quat_to_matrix(qr), ref["ref_body_ang_vel"][m, 0])
    np.testing.assert_allclose(v[m, 3:6], ang_body, atol=2e-6)
    np.testing.assert_allclose(v[m, 6:], ref["ref_joint_vel"][m], atol=1e-6)


def test_reset_state_noise_ranges(mjm):
    n = 3000
    rng = np.random.default_rng()
    ref, wa = _reference_state(rng, n, mjm)
    cfg = RandomizationConfig(seed=int(rng.integers(1 << 30)))
    dr = _randomizer(mjm, n, cfg)
    qpos, qvel = wp.zeros((n, 36), dtype=float, device=DEV), wp.zeros((n, 35), dtype=float, device=DEV)
    dr.reset_state(_mask(np.ones(n)), *wa.values(), qpos, qvel)
    p, v = qpos.numpy().astype(np.float64), qvel.numpy().astype(np.float64)
    dp = p[:, :3] - ref["ref_body_pos"][:, 0]
    for k, (lo, hi) in enumerate(cfg.reset_pos):
        _check_uniform(dp[:, k], lo, hi, f"pos{k}")
    # Orientation noise: R_delta = R(q) R(q_ref)ᵀ, extrinsic XYZ angles recovered from it.
    rd = _quat_to_matrix(p[:, 3:7]) @ np.swapaxes(_quat_to_matrix(ref["ref_body_quat"][:, 0]), -1, -2)
    rpy = np.stack(
        [np.arctan2(rd[:, 2, 1], rd[:, 2, 2]), -np.arcsin(rd[:, 2, 0]), np.arctan2(rd[:, 1, 0], rd[:, 0, 0])],
        -1,
    )
    for k, (lo, hi) in enumerate(cfg.reset_rpy):
        _check_uniform(rpy[:, k], lo - 1e-5, hi + 1e-5, f"rpy{k}")
    dv = v[:, :3] - ref["ref_body_lin_vel"][:, 0]
    for k, (lo, hi) in enumerate(cfg.reset_lin_vel):
        _check_uniform(dv[:, k], lo, hi, f"lin{k}")
    w_world = np.einsum("nij,nj->ni", _quat_to_matrix(p[:, 3:7]), v[:, 3:6])
    dw = w_world - ref["ref_body_ang_vel"][:, 0]
    for k, (lo, hi) in enumerate(cfg.reset_ang_vel):
        _check_uniform(dw[:, k], lo - 1e-5, hi + 1e-5, f"ang{k}")
    assert abs(np.corrcoef(dp[:, 0], dv[:, 0])[0, 1]) < 0.1  # distinct streams per quantity
    lo_j, hi_j = mjm.jnt_range[1:, 0], mjm.jnt_range[1:, 1]
    assert np.all(p[:, 7:] >= lo_j - 1e-6) and np.all(p[:, 7:] <= hi_j + 1e-6)
    inner = (ref["ref_joint_pos"] - 0.1 > lo_j) & (ref["ref_joint_pos"] + 0.1 < hi_j)
    _check_uniform((p[:, 7:] - ref["ref_joint_pos"])[inner], -0.1 - 1e-6, 0.1 + 1e-6, "joints")
    np.testing.assert_allclose(v[:, 6:], ref["ref_joint_vel"], atol=1e-6)


def test_device_counter_drives_the_streams(mjm):
    """Launch counters live on the device (graph capture): each launcher advances ``calls`` by one,
    so repeated calls draw anew, and the same counter value reproduces the same draws."""
    c = make_counter(DEV, COUNTER_MAX - 1)
    got = []
    for _ in range(3):
        advance_counter(c)
        got.append(int(c.numpy()[0]))
    assert got == [COUNTER_MAX, 0, 1]  # 31-bit wrap, as the old Python counter masked
    assert int(make_counter(DEV, -1).numpy()[0]) == COUNTER_MAX

    n = 256
    model = _model(mjm, n)
    dr = _randomizer(mjm, n, RandomizationConfig(seed=3))
    mask = _mask(np.ones(n))
    draws = []
    for _ in range(2):
        dr.randomize_contacts(mask, model.geom_friction, model.geom_solref)
        draws.append(model.geom_friction.numpy().copy())
    assert int(dr.calls.numpy()[0]) == 2
    assert not np.array_equal(draws[0], draws[1])  # the counter moved on: new draws
    dr.calls.assign(np.array([0], np.int32))  # rewind: the first draw again
    dr.randomize_contacts(mask, model.geom_friction, model.geom_solref)
    np.testing.assert_array_equal(model.geom_friction.numpy(), draws[0])
    dr.arm_pushes(mask)
    dr.push(wp.zeros((n, 36), dtype=float, device=DEV), wp.zeros((n, 35), dtype=float, device=DEV), 0.02)
    assert int(dr.calls.numpy()[0]) == 3  # arm + push; disabled pushes launch nothing random
