"""The PyTorch twin computes what the task kernels compute, on a real 4-world TrackingEnv state (CPU)."""

from dataclasses import replace

import numpy as np
import pytest
import torch
import warp as wp

from fast_warp import robot
from fast_warp.bench.torch_twin import TorchTwin
from fast_warp.env import EnvConfig, TrackingEnv
from fast_warp.kernels.rewards import RewardComputer

N = 4
TOL = dict(rtol=1e-4, atol=1e-5)


def close(a, b, **kw) -> None:
    a = wp.to_torch(a) if isinstance(a, wp.array) else a
    torch.testing.assert_close(a.reshape(b.shape).to(b.dtype), b, **(kw or TOL))


@pytest.fixture(scope="module")
def setup():
    wp.config.quiet = True
    env = TrackingEnv(EnvConfig(num_worlds=N, device="cpu", seed=3))
    gen = torch.Generator().manual_seed(0)
    for _ in range(4):
        env.step(0.3 * torch.randn(N, 29, generator=gen))
    with wp.ScopedDevice(env.wp_device):
        env._measure()  # kernel outputs for the current (post-reset) state
    return env, TorchTwin(env)


def kernel_terms(env, qpos, xpos, rewards=None):
    """Terminations and rewards from the kernels for (possibly perturbed) qpos/xpos."""
    r = env.ref
    wq, wx = wp.from_torch(qpos), wp.from_torch(xpos, dtype=wp.vec3)
    t, rw = env.terminations, rewards or env.rewards
    with wp.ScopedDevice(env.wp_device):
        t.compute(replace(env.termination_inputs, qpos=wq, xpos=wx), r)
        rw.compute(replace(env.reward_inputs, qpos=wq, xpos=wx), r)  # the perturbed state, else the env's
    return t, rw


def twin_terms(env, tw, qpos, xpos, m):
    s = env.sim
    term = tw.terminations(
        qpos, s.qvel, xpos, s.xquat, m["ref"], env.episode_length_buf, env.max_episode_length,
        env.motion_time, env.world_duration,
    )  # fmt: skip
    rew = tw.rewards(
        qpos, xpos, s.xquat, m["body_lin_vel"], m["body_ang_vel"], m["com"], m["cop"], m["foot_contact"],
        m["undesired_count"], env.actions, env.last_actions, term["terminated"], m["ref"],
    )  # fmt: skip
    return term, rew


def twin_measure(env, tw) -> dict:
    s = env.sim
    lin, ang = tw.body_velocities(s.xpos, s.subtree_com, s.cvel)
    com = tw.com(s.body_mass, s.xipos)
    ref = tw.reference(env.clip_id, env.motion_time, wp.to_torch(env.origin), s.xpos, s.xquat)
    return dict(body_lin_vel=lin, body_ang_vel=ang, com=com, ref=ref, **tw.contacts(com, lin))


def test_measurements_match(setup):
    env, tw = setup
    m = twin_measure(env, tw)
    close(env.body_lin_vel, m["body_lin_vel"])
    close(env.body_ang_vel, m["body_ang_vel"])
    close(env.com, m["com"])
    c = env.contacts
    assert m["foot_force"].sum() > 100.0, "state should have feet on the floor"
    for name in ("foot_force", "body_force"):
        close(getattr(c, name), m[name], rtol=1e-5, atol=1e-3)
    for name in ("foot_contact", "foot_slip", "cop", "cop_valid", "undesired_count"):
        close(getattr(c, name), m[name])
    for name, value in env.ref.torch().items():
        close(value, m["ref"][name])


def test_terminations_and_rewards_match(setup):
    env, tw = setup
    m = twin_measure(env, tw)
    s = env.sim
    qpos, xpos = s.qpos.clone(), s.xpos.clone()
    for q, x in ((s.qpos, s.xpos), (qpos, xpos)):
        if q is qpos:  # perturbed copy: root drop, hand lift, NaN state
            xpos[1, 1, 2] -= 0.5
            xpos[2, robot.body_index(robot.HAND_BODIES[0]) + 1, 2] += 0.4
            qpos[3, 0] = float("nan")
        t, rw = kernel_terms(env, q, x)
        term, rew = twin_terms(env, tw, q, x, m)
        for name in ("terminated", "time_out", "nonfinite", "reason"):
            close(getattr(t, name), term[name])
        if q is qpos:
            assert term["reason"].tolist()[1:] == [1, 4, 16] and term["terminated"][1:].all()
            ok = torch.arange(N) != 3  # NaN world: both NaN in the body terms
            close(wp.to_torch(rw.terms)[ok], rew["terms"][ok])
        else:
            close(rw.terms, rew["terms"])
            close(rw.reward, rew["reward"])
        close(rw.w_track, rew["w_track"])


@pytest.mark.parametrize("shape", ["gaussian", "exp", "paper"])
def test_reward_variants_match(setup, shape):
    """Active CoM-aware down-weighting and balance penalty (small τ and margin), every balance shape."""
    env, tw = setup
    cfg = replace(env.rewards.cfg, track_tau=0.0, track_kappa=0.02, balance_margin=0.0, balance_shape=shape)
    rc = RewardComputer(cfg, env.sim.mjm, N, env.wp_device)
    tw.set_reward_config(cfg)
    try:
        _, rw = kernel_terms(env, env.sim.qpos, env.sim.xpos, rc)
        _, rew = twin_terms(env, tw, env.sim.qpos, env.sim.xpos, twin_measure(env, tw))
        assert (rew["w_track"] < 1.0).any()
        close(rc.terms, rew["terms"])
        close(rc.reward, rew["reward"])
        close(rc.w_track, rew["w_track"])
    finally:
        tw.set_reward_config(env.rewards.cfg)


def test_observations_match(setup):
    env, tw = setup
    s, m = env.sim, twin_measure(env, tw)
    actor_k, critic_k = wp.zeros_like(env.wp_obs_actor), wp.zeros_like(env.wp_obs_critic)
    with wp.ScopedDevice(env.wp_device):
        env.observer.write_actor(actor_k, 0, noise=False)
        env.observer.write_critic(critic_k)
    args = (s.qpos, s.qvel, s.xpos, s.xquat, m["body_lin_vel"], m["body_ang_vel"], env.actions)
    actor = tw.actor_obs(*args, env.default_joint_pos, m["ref"])
    critic = tw.critic_obs(actor, s.xpos, s.xquat, m["com"], m["cop"], m["foot_contact"], m["ref"])
    close(actor_k, actor, rtol=1e-4, atol=1e-4)
    close(critic_k, critic, rtol=1e-4, atol=1e-4)
    noisy = tw.actor_obs(*args, env.default_joint_pos, m["ref"], noise=True)
    d = (noisy - actor).abs()
    assert (d <= tw.noise_scale + 1e-6).all() and (d[:, tw.noise_scale == 0] == 0).all()
    assert (d[:, tw.noise_scale > 0] > 0).float().mean() > 0.9


def test_reset_state_and_sampler_match(setup):
    env, tw = setup
    s, r = env.sim, env.ref
    mask = torch.tensor([True, False, True, True])
    qpos_k, qvel_k = s.qpos.clone(), s.qvel.clone()
    qpos_t, qvel_t = s.qpos.clone(), s.qvel.clone()
    env.randomizer.reset_state(
        wp.from_torch(mask), r.body_pos_w, r.body_quat_w, r.body_lin_vel_w, r.body_ang_vel_w, r.joint_pos,
        r.joint_vel, wp.from_torch(qpos_k), wp.from_torch(qvel_k), noise=False,
    )  # fmt: skip
    tw.reset_state(mask, twin_measure(env, tw)["ref"], qpos_t, qvel_t, noise=False)
    close(qpos_k, qpos_t)
    close(qvel_k, qvel_t)

    sp = env.sampler
    failed = torch.tensor([True, False, False, True])
    time = torch.minimum(env.world_duration, torch.tensor([3.1, 0.5, 4.0, 2.2]))
    sp.record(wp.from_torch(mask), wp.from_torch(failed), env.wp_clip_id, wp.from_torch(time))
    tw.sampler_record(mask, failed, env.clip_id, time)
    for name in ("seg_visit_win", "seg_fail_win", "mot_ep_win", "mot_fail_win"):
        close(getattr(sp, name), getattr(tw, name))
    assert tw.seg_visit_win.sum() > mask.sum(), "some episodes should span several segments"
    sp.update()
    tw.sampler_update()
    for name in ("seg_fail", "seg_visit", "mot_fail", "mot_ep", "seg_cdf", "mot_cdf"):
        close(getattr(sp, name), getattr(tw, name))


def test_random_parts_in_range(setup):
    env, tw = setup
    s = env.sim
    mask = torch.tensor([False, True, True, False])
    clip, time = env.clip_id.clone(), env.motion_time.clone()
    tw.sampler_sample(mask, clip, time)
    assert torch.equal(clip[~mask], env.clip_id[~mask]) and torch.equal(time[~mask], env.motion_time[~mask])
    dur = env.clip_durations[clip.long()]
    assert ((time >= 0) & (time <= dur + 1e-6)).all() and (clip < len(env.motions.names)).all()
    seg = torch.floor(time / tw.scfg.segment_s).long().clamp_max(tw.seg_offset[clip.long() + 1] - 1)
    assert torch.equal(tw.world_start_seg[mask].long(), seg[mask])

    fr_before = s.geom_friction.clone()
    tw.randomize_contacts(mask)
    g = tw.foot_geoms
    mu = s.geom_friction[:, g, 0]
    assert torch.equal(mu[~mask], fr_before[~mask][:, g, 0])
    assert ((mu[mask] >= 0.3) & (mu[mask] <= 1.2)).all() and (mu[mask] == mu[mask][:, :1]).all()

    tw.push_timer = torch.tensor([0.01, 5.0, 0.01, 5.0])
    qvel = s.qvel.clone()
    pushed = tw.push(s.qpos, qvel)
    assert pushed.tolist() == [1, 0, 1, 0]
    assert torch.equal(qvel[1::2], s.qvel[1::2]) and not torch.equal(qvel[::2], s.qvel[::2])
    assert ((qvel - s.qvel)[:, :2].abs() <= 0.5 + 1e-6).all() and (tw.push_timer >= 0.99).all()
    np.testing.assert_array_equal(qvel[:, 6:].numpy(), s.qvel[:, 6:].numpy())


def test_step_task_runs(setup):
    env, tw = setup
    for i in range(3):
        mask = torch.tensor([i == 1, False, False, True])
        out = tw.step_task(0.3 * torch.randn(n := N, 29), reset_mask=mask if i else None)
        assert out["policy"].shape == env.obs_actor.shape and out["critic"].shape == env.obs_critic.shape
        assert torch.isfinite(out["policy"]).all() and torch.isfinite(out["reward"]).all()
        assert out["reward"].shape == (n,) and out["dones"].dtype == torch.bool
