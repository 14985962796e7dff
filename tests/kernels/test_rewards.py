"""Reward kernel vs a float64 NumPy/SciPy reference of the paper's reward table on random states."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import warp as wp
from scipy.spatial.transform import Rotation

from fast_warp import config_cli, robot
from fast_warp.kernels import rewards as rewards_mod
from fast_warp.kernels.reference import ReferenceState
from fast_warp.kernels.rewards import (
    REWARD_TABLE,
    REWARD_TERMS,
    RewardComputer,
    RewardConfig,
    RewardInputs,
    soft_joint_limits,
    terms_markdown_table,
)

from .conftest import np_quat_mul, random_quats

DEV = "cpu"
NJ, NB = robot.NUM_JOINTS, robot.NUM_BODIES
TRACKED = robot.body_indices(robot.TRACKED_BODIES)
A = robot.body_index(robot.ANCHOR_BODY)


def _small_rotations(rng, shape, scale):
    rv = rng.normal(size=shape + (3,)) * scale
    return Rotation.from_rotvec(rv.reshape(-1, 3)).as_quat()[:, [3, 0, 1, 2]].reshape(shape + (4,))


def _random_state(rng, n, lower, upper):
    """Robot state near a random reference so that every term is away from 0 and 1."""
    ref = dict(
        joint_pos=rng.uniform(lower, upper, size=(n, NJ)), joint_vel=rng.normal(size=(n, NJ)),
        body_pos_w=rng.normal(size=(n, NB, 3)), body_quat_w=random_quats(rng, n * NB).reshape(n, NB, 4),
        body_lin_vel_w=rng.normal(size=(n, NB, 3)), body_ang_vel_w=rng.normal(size=(n, NB, 3)) * 3,
        com_w=rng.normal(size=(n, 3)), contact=rng.integers(0, 2, size=(n, 2)).astype(float),
        body_pos_relative_w=rng.normal(size=(n, NB, 3)),
        body_quat_relative_w=random_quats(rng, n * NB).reshape(n, NB, 4),
        yaw_delta=random_quats(rng, n), anchor_pos_b=rng.normal(size=(n, 3)),
        anchor_quat_b=random_quats(rng, n),
    )  # fmt: skip
    # the anchor is a tracked body too: its relative target is the global one here (δ = identity)
    ref["body_pos_relative_w"][:, A] = ref["body_pos_w"][:, A]
    ref["body_quat_relative_w"][:, A] = ref["body_quat_w"][:, A]
    d_ref = np.linspace(0.0, 0.5, n)  # below and above τ, beyond the w_min floor
    ang = rng.uniform(0, 2 * np.pi, size=n)
    ref["cop_w"] = ref["com_w"] + np.stack([d_ref * np.cos(ang), d_ref * np.sin(ang), rng.normal(size=n)], -1)

    xpos = np.zeros((n, 31, 3))
    xquat = np.zeros((n, 31, 4))
    xpos[:, 1:] = ref["body_pos_relative_w"] + rng.normal(size=(n, NB, 3)) * 0.15
    xpos[:, A + 1] = ref["body_pos_w"][:, A] + rng.normal(size=(n, 3)) * 0.2  # anchor compared globally
    xquat[:, 1:] = np_quat_mul(_small_rotations(rng, (n, NB), 0.3), ref["body_quat_relative_w"])
    # 0.2 rad about the anchor: its σ is 0.4 rad, and 0.3 left the median term near 0.02 for some seeds
    xquat[:, A + 1] = np_quat_mul(_small_rotations(rng, (n,), 0.2), ref["body_quat_w"][:, A])
    xquat[:, 1:] *= rng.choice([-1.0, 1.0], size=(n, NB, 1))  # sign of q must not matter
    qpos = np.zeros((n, 36))
    qpos[:, 7:] = ref["joint_pos"] + rng.normal(size=(n, NJ)) * 0.3
    qpos[:, 7:][rng.random(size=(n, NJ)) < 0.2] += 1.0  # some joints beyond the soft limits
    robot_state = dict(
        qpos=qpos, xpos=xpos, xquat=xquat,
        body_lin_vel=ref_like(ref["body_lin_vel_w"], rng, 0.5),
        body_ang_vel=ref_like(ref["body_ang_vel_w"], rng, 1.5),
        com=rng.normal(size=(n, 3)), foot_contact=rng.integers(0, 2, size=(n, 2)).astype(float),
        undesired_count=rng.integers(0, 4, size=n).astype(float),
        actions=rng.normal(size=(n, NJ)), last_actions=rng.normal(size=(n, NJ)),
        terminated=rng.random(size=n) < 0.5,
    )  # fmt: skip
    d_rob = rng.uniform(0.0, 0.4, size=n)
    robot_state["cop"] = robot_state["com"] + np.stack([d_rob, 0 * d_rob, rng.normal(size=n)], -1)
    return robot_state, ref


def ref_like(ref_vel, rng, scale):
    out = np.zeros((ref_vel.shape[0], 31, 3))
    out[:, 1:] = ref_vel + rng.normal(size=ref_vel.shape) * scale
    return out


def _to_warp(robot_state, ref):
    types = {2: float, 3: wp.vec3, 4: wp.quat}

    def wa(x):
        if x.dtype == bool:
            return wp.array(x, dtype=wp.bool, device=DEV)
        dt = (
            types[x.shape[-1]]
            if x.ndim == 3 or (x.ndim == 2 and x.shape[-1] in (3, 4) and x.shape[0] > 0)
            else float
        )
        if x.ndim == 2 and x.shape[-1] in (NJ, 36, 2):
            dt = float
        return wp.array(x, dtype=dt, device=DEV)

    rs = {k: wa(v) for k, v in robot_state.items()}
    rf = ReferenceState(**{k: wa(v) for k, v in ref.items()})
    return rs, rf


def _np_rewards(cfg, s, r, lower, upper):
    def gauss(e, sigma):
        return np.exp(-e / sigma**2)

    def ang_err_sq(q_des, q):  # ‖log(R_des Rᵀ)‖² via SciPy
        rd = Rotation.from_quat(q_des.reshape(-1, 4)[:, [1, 2, 3, 0]])
        rr = Rotation.from_quat(q.reshape(-1, 4)[:, [1, 2, 3, 0]])
        return ((rd * rr.inv()).magnitude() ** 2).reshape(q.shape[:-1])

    d_ref = np.linalg.norm(r["com_w"][:, :2] - r["cop_w"][:, :2], axis=1)
    wt = np.clip(np.exp(-np.maximum(0, d_ref - cfg.track_tau) / cfg.track_kappa), cfg.track_w_min, 1.0)
    if not cfg.com_aware:
        wt = np.ones_like(wt)
    xp, xq = s["xpos"][:, 1:], s["xquat"][:, 1:]
    q = s["qpos"][:, 7:]
    d = np.linalg.norm(s["com"][:, :2] - s["cop"][:, :2], axis=1)
    e = np.maximum(d - cfg.balance_margin, 0.0)
    bal = {
        "gaussian": 1 - np.exp(-(e**2) / cfg.balance_scale**2),
        "exp": 1 - np.exp(-e / cfg.balance_scale**2),
        "paper": np.exp(-e / cfg.balance_scale**2),
    }[cfg.balance_shape]
    tr = np.ix_(np.arange(len(q)), TRACKED)

    def mean_sq(a, b):  # mean over tracked bodies of ‖a − b‖²
        return ((a[tr] - b[tr]) ** 2).sum(-1).mean(1)

    v = dict(
        joint_pos=wt * gauss(((r["joint_pos"] - q) ** 2).mean(1), cfg.sigma_joint_pos),
        body_pos=wt * gauss(mean_sq(r["body_pos_relative_w"], xp), cfg.sigma_body_pos),
        body_ori=gauss(ang_err_sq(r["body_quat_relative_w"][tr], xq[tr]).mean(1), cfg.sigma_body_ori),
        body_lin_vel=gauss(mean_sq(r["body_lin_vel_w"], s["body_lin_vel"][:, 1:]), cfg.sigma_body_lin_vel),
        body_ang_vel=gauss(mean_sq(r["body_ang_vel_w"], s["body_ang_vel"][:, 1:]), cfg.sigma_body_ang_vel),
        anchor_pos=wt * gauss(((r["body_pos_w"][:, A] - xp[:, A]) ** 2).sum(-1), cfg.sigma_anchor_pos),
        anchor_ori=gauss(ang_err_sq(r["body_quat_w"][:, A], xq[:, A]), cfg.sigma_anchor_ori),
        contact_mask=1 - np.abs(s["foot_contact"] - r["contact"]).sum(1) / 2,
        action_rate=((s["actions"] - s["last_actions"]) ** 2).sum(1),
        undesired_contacts=s["undesired_count"],
        balance=bal,
        termination=s["terminated"].astype(float),
        joint_limits=(np.maximum(lower - q, 0) + np.maximum(q - upper, 0)).sum(1),
    )  # fmt: skip
    weights = {t: getattr(cfg, f"w_{t}") for t in REWARD_TERMS}
    if not cfg.com_aware:
        weights["balance"] = 0.0
    scale = cfg.dt if cfg.scale_by_dt else 1.0
    terms = np.stack([weights[t] * scale * v[t] for t in REWARD_TERMS], 1)
    return terms, wt, v


@pytest.mark.parametrize(
    "overrides",
    [{}, {"com_aware": False}, {"balance_shape": "exp", "scale_by_dt": False}, {"balance_shape": "paper"}],
)
def test_rewards_match_numpy(sim4, rng, overrides):
    cfg = dataclasses.replace(RewardConfig(), **overrides)
    n = 8
    lower, upper = soft_joint_limits(sim4.mjm, cfg.soft_limit_factor)
    s, r = _random_state(rng, n, lower, upper)
    ws, wr = _to_warp(s, r)
    rc = RewardComputer(cfg, sim4.mjm, n, DEV)
    rc.compute(RewardInputs(**{f.name: ws[f.name] for f in dataclasses.fields(RewardInputs)}), wr)
    terms, wt, v = _np_rewards(cfg, s, r, lower, upper)
    got = rc.terms.numpy()
    # The float32 CoM/CoP coordinates (|x| of a few m) leave ~1e-6 m of rounding in d = ‖CoM − CoP‖. Just
    # past the margin e = d − margin is small, and the penalty's slope (at most 1/scale² per m) turns that
    # into an absolute error that no relative tolerance covers: the balance term gets that much atol.
    w_bal = cfg.w_balance * (cfg.dt if cfg.scale_by_dt else 1.0) * cfg.com_aware
    bal_atol = abs(w_bal) / cfg.balance_scale**2 * 2e-6
    for k, name in enumerate(REWARD_TERMS):
        atol = max(1e-6, bal_atol) if name == "balance" else 1e-6
        np.testing.assert_allclose(got[:, k], terms[:, k], rtol=2e-4, atol=atol, err_msg=name)
    np.testing.assert_allclose(rc.reward.numpy(), terms.sum(1), rtol=2e-4, atol=1e-5 + bal_atol)
    np.testing.assert_allclose(rc.w_track.numpy(), wt, rtol=1e-5, atol=1e-6)
    # the random states exercise each term in its interior
    for name in ("joint_pos", "body_pos", "body_ori", "anchor_pos", "anchor_ori"):
        assert 0.02 < np.median(v[name]) < 0.98, name
    assert v["joint_limits"].max() > 0.1
    if cfg.com_aware:
        assert wt.min() == pytest.approx(cfg.track_w_min) and wt.max() == 1.0


def test_reward_table_derives_config_slots_and_docs():
    """One row per term: its w_/sigma_ fields (defaults, flags), its kernel slot and its docs row."""
    cfg = RewardConfig()
    fields = [f.name for f in dataclasses.fields(RewardConfig)]
    for k, t in enumerate(REWARD_TABLE):
        assert getattr(rewards_mod, f"T_{t.name.upper()}") == k == REWARD_TERMS.index(t.name)
        assert getattr(cfg, f"w_{t.name}") == t.weight
        assert (f"sigma_{t.name}" in fields) == (t.sigma is not None), t.name
        if t.sigma is not None:
            assert getattr(cfg, f"sigma_{t.name}") == t.sigma
    np.testing.assert_allclose(cfg.weights(), [t.weight * cfg.dt for t in REWARD_TABLE])
    # the flags users and saved configs name stay what they were
    flags = config_cli.flag_paths(cfg)
    for name in ("w_joint_pos", "w_balance", "sigma_joint_pos", "sigma_anchor_ori", "track_tau"):
        assert name in flags
    assert config_cli.from_dict(RewardConfig, {"w_balance": -1.0, "sigma_body_pos": 0.2}) == (
        dataclasses.replace(cfg, w_balance=-1.0, sigma_body_pos=0.2)
    )
    docs = (Path(__file__).parents[2] / "docs" / "rewards.md").read_text(encoding="utf-8")
    table = terms_markdown_table()
    assert table in docs, f"docs/rewards.md: replace the reward-term table with\n{table}"


def test_soft_joint_limits(sim4):
    lower, upper = soft_joint_limits(sim4.mjm, 0.9)
    rng_ = sim4.mjm.jnt_range[1:]
    np.testing.assert_allclose(upper - lower, 0.9 * (rng_[:, 1] - rng_[:, 0]))
    np.testing.assert_allclose(upper + lower, rng_[:, 1] + rng_[:, 0])


def test_real_state_tracking_itself_scores_full(sim4):
    """Real G1 state as its own reference (through lookup_reference): tracking terms at their weights."""
    from types import SimpleNamespace

    from fast_warp.kernels.body_state import compute_body_velocities
    from fast_warp.kernels.com import compute_com
    from fast_warp.kernels.contacts import ContactSensor
    from fast_warp.kernels.reference import lookup_reference

    sim = sim4
    sim.reset_to_default()
    for _ in range(10):
        sim.step()
    sim.forward()
    n, d = sim.num_worlds, sim.data
    v3 = wp.vec3
    com = wp.zeros(n, dtype=v3, device=DEV)
    lin, ang = wp.zeros((n, 31), dtype=v3, device=DEV), wp.zeros((n, 31), dtype=v3, device=DEV)
    compute_com(sim.model.body_mass, d.xipos, com)
    compute_body_velocities(d.xpos, d.subtree_com, d.cvel, lin, ang)
    cs = ContactSensor(sim.mjm, n, DEV)
    cs.compute(d, com, lin)
    # world 0's state as a 1-frame clip
    wa = lambda x, dt: wp.array(np.ascontiguousarray(x), dtype=dt, device=DEV)  # noqa: E731
    lib = SimpleNamespace(
        joint_pos=wa(sim.joint_pos[:1].numpy(), float), joint_vel=wa(sim.joint_vel[:1].numpy(), float),
        body_pos_w=wa(sim.xpos[:1, 1:].numpy(), v3), body_quat_w=wa(sim.xquat[:1, 1:].numpy(), wp.quat),
        body_lin_vel_w=wa(lin.numpy()[:1, 1:], v3), body_ang_vel_w=wa(ang.numpy()[:1, 1:], v3),
        com_w=wa(com.numpy()[:1], v3), cop_w=wa(cs.cop.numpy()[:1], v3),
        contact=wa(cs.foot_contact.numpy()[:1], float),
        clip_start=wa(np.array([0]), wp.int32), clip_length=wa(np.array([1]), wp.int32), fps=50.0,
    )  # fmt: skip
    ref = ReferenceState.zeros(n, DEV)
    zeros_i = wp.zeros(n, dtype=wp.int32, device=DEV)
    lookup_reference(lib, zeros_i, wp.zeros(n, dtype=float, device=DEV), wp.zeros(n, dtype=v3, device=DEV),
                     d.xpos, d.xquat, ref)  # fmt: skip
    cfg = RewardConfig()
    rc = RewardComputer(cfg, sim.mjm, n, DEV)
    act = wp.zeros((n, NJ), dtype=float, device=DEV)
    bad = wp.zeros(n, dtype=wp.bool, device=DEV)
    robot_in = RewardInputs(
        d.qpos, d.xpos, d.xquat, lin, ang, com, cs.cop, cs.foot_contact, cs.undesired_count, act, act, bad
    )
    rc.compute(robot_in, ref)
    terms = rc.terms.numpy()
    expect = cfg.weights()
    # all worlds run the same deterministic physics from the same pose: each tracks world 0 exactly
    for name in (
        "joint_pos",
        "body_pos",
        "body_ori",
        "body_lin_vel",
        "body_ang_vel",
        "anchor_pos",
        "anchor_ori",
    ):
        k = REWARD_TERMS.index(name)
        np.testing.assert_allclose(terms[:, k], expect[k], rtol=1e-3, err_msg=name)
    assert (cs.foot_contact.numpy() == 1.0).all()
    k = REWARD_TERMS.index("contact_mask")
    np.testing.assert_allclose(terms[:, k], expect[k], rtol=1e-6)
    for name in ("action_rate", "undesired_contacts", "balance", "termination", "joint_limits"):
        assert terms[:, REWARD_TERMS.index(name)].max() <= 0.0, name
    np.testing.assert_allclose(rc.w_track.numpy(), 1.0)  # standing: reference CoM above its CoP
