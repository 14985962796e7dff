"""Rewards, terminations and observations of a step read one kinematic state: the post-step one.

After ``mjw.step`` (forward, then integrate) Data's kinematics are those of the last substep's start,
one substep behind qpos/qvel. ``TrackingEnv._step_device`` refreshes every world's kinematics right
after the physics; these tests snapshot what the reward and termination kernels are handed and
compare it with float64 CPU MuJoCo (``mj_kinematics`` + ``mj_comPos`` + ``mj_comVel``) of the
post-step qpos/qvel. On the previous order (kinematics refreshed only after the reset) the
snapshots are one substep stale: millimetres in positions, up to ~2 m/s in velocities.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import torch
import warp as wp

from fast_warp.env import EnvConfig, TrackingEnv

from .test_tracking_env import NUM_WORLDS, motion_dir  # noqa: F401  (module fixture)

STEPS = 6


def _make(motion_dir, **kw) -> TrackingEnv:  # noqa: F811
    cfg = EnvConfig(
        num_worlds=NUM_WORLDS,
        device="cpu",
        motions=str(motion_dir),
        seed=11,
        randomize=False,
        obs_noise=False,
        **kw,
    )  # randomize off: the nominal model (body CoMs, masses) is CPU MuJoCo's
    return TrackingEnv(cfg)


def _snapshot(env: TrackingEnv) -> dict[str, np.ndarray]:
    t, d = wp.to_torch, env.sim.data
    out = {
        "qpos": t(d.qpos), "qvel": t(d.qvel), "xpos": t(d.xpos), "xquat": t(d.xquat),
        "lin": t(env.body_lin_vel), "ang": t(env.body_ang_vel), "com": t(env.com),
    }  # fmt: skip
    out.update({f"ref.{k}": v for k, v in env.ref.torch().items()})
    return {k: v.detach().clone().double().numpy() for k, v in out.items()}


def _spy(env: TrackingEnv, monkeypatch) -> dict[str, list]:
    """Record the state the termination and reward kernels read, at the moment they run."""
    seen: dict[str, list] = {"terminations": [], "rewards": []}
    for name, obj in (("terminations", env.terminations), ("rewards", env.rewards)):
        compute = obj.compute

        def spy(*args, _compute=compute, _name=name):
            seen[_name].append(_snapshot(env))
            return _compute(*args)

        monkeypatch.setattr(obj, "compute", spy)
    return seen


def _mujoco_f64(mjm: mujoco.MjModel, qpos: np.ndarray, qvel: np.ndarray) -> dict[str, np.ndarray]:
    """Float64 kinematics of each world's (qpos, qvel): body poses, body-origin velocities, robot CoM."""
    d = mujoco.MjData(mjm)
    out: dict[str, list] = {"xpos": [], "xquat": [], "lin": [], "ang": [], "com": []}
    res = np.zeros(6)
    for q, v in zip(qpos, qvel, strict=True):
        d.qpos[:], d.qvel[:] = q, v
        mujoco.mj_kinematics(mjm, d)
        mujoco.mj_comPos(mjm, d)
        mujoco.mj_comVel(mjm, d)
        lin, ang = np.zeros((mjm.nbody, 3)), np.zeros((mjm.nbody, 3))
        for b in range(1, mjm.nbody):
            mujoco.mj_objectVelocity(mjm, d, mujoco.mjtObj.mjOBJ_XBODY, b, res, 0)  # [ω, v] at xpos, world
            ang[b], lin[b] = res[:3], res[3:]
        out["xpos"].append(d.xpos.copy())
        out["xquat"].append(d.xquat.copy())
        out["lin"].append(lin)
        out["ang"].append(ang)
        out["com"].append(d.subtree_com[1].copy())  # the pelvis subtree: the whole robot
    return {k: np.stack(v) for k, v in out.items()}


TOL = {"xpos": 2e-5, "xquat": 2e-5, "lin": 2e-4, "ang": 2e-4, "com": 2e-5}  # float32 vs float64


@pytest.mark.parametrize(
    "backend,fast_reset", [("mujoco_warp", True), ("mujoco_warp", False), ("newton", True), ("newton", False)]
)
def test_rewards_and_terminations_read_the_post_step_state(motion_dir, monkeypatch, backend, fast_reset):  # noqa: F811
    """Newton too: SolverMuJoCo steps its mujoco-warp Data with ``mjw.step``, the same staleness."""
    if backend == "newton":
        pytest.importorskip("newton")
    env = _make(motion_dir, fast_reset=fast_reset, backend=backend)
    seen = _spy(env, monkeypatch)
    gen = torch.Generator().manual_seed(3)
    for step in range(STEPS):
        _, _, dones, _ = env.step(1.5 * torch.randn(NUM_WORLDS, env.num_actions, generator=gen))
        rew, term = seen["rewards"][-1], seen["terminations"][-1]
        want = _mujoco_f64(env.sim.mjm, rew["qpos"], rew["qvel"])
        for k, atol in TOL.items():
            np.testing.assert_allclose(
                rew[k], want[k], atol=atol, rtol=1e-5, err_msg=f"rewards' {k}, step {step}"
            )
        for k in ("qpos", "xpos", "xquat"):
            np.testing.assert_array_equal(term[k], rew[k], err_msg=f"terminations' {k}, step {step}")
        # The observations of the worlds that ran on read the same state as their rewards, bit for bit.
        obs, keep = _snapshot(env), ~dones.numpy()
        for k in obs:
            np.testing.assert_array_equal(obs[k][keep], rew[k][keep], err_msg=f"{k}, step {step}")
    assert len(seen["rewards"]) == len(seen["terminations"]) == STEPS
    assert np.abs(want["lin"]).max() > 0.5  # a moving state, not the default pose


def test_reset_worlds_observe_their_new_state(motion_dir):  # noqa: F811
    """After the reset, Data's kinematics of every world (reset or not) are those of its qpos/qvel."""
    env = _make(motion_dir)
    gen = torch.Generator().manual_seed(4)
    done_seen = 0
    for _ in range(25):
        _, _, dones, _ = env.step(2.0 * torch.randn(NUM_WORLDS, env.num_actions, generator=gen))
        done_seen += int(dones.sum())
        got = _snapshot(env)
        want = _mujoco_f64(env.sim.mjm, got["qpos"], got["qvel"])
        for k, atol in TOL.items():
            np.testing.assert_allclose(got[k], want[k], atol=atol, rtol=1e-5, err_msg=k)
    assert done_seen > 0, "large random actions must end some episodes"
