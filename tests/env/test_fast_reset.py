"""EnvConfig.fast_reset: the reset path on reset worlds only and the fused kinematics (every world after the
physics, the reset worlds after the reset), against the previous path (all-world lookup, torch masked
fills, mujoco-warp kinematics + com_pos + com_vel of every world at both points), on the CPU."""

from __future__ import annotations

import torch
import warp as wp

from fast_warp.env import EnvConfig, TrackingEnv

from .test_tracking_env import NUM_WORLDS, motion_dir  # noqa: F401  (module fixture)


def _make(motion_dir, **kw) -> TrackingEnv:  # noqa: F811
    return TrackingEnv(EnvConfig(num_worlds=NUM_WORLDS, device="cpu", motions=str(motion_dir), seed=5, **kw))


def _state(env: TrackingEnv) -> dict[str, torch.Tensor]:
    """Every per-world buffer the reset path writes, rows = worlds (cloned)."""
    t, r = wp.to_torch, env.randomizer
    out = {
        "qpos": env.sim.qpos, "qvel": env.sim.qvel, "clip": env.clip_id, "time": env.motion_time,
        "duration": env.world_duration, "length": env._episode_length, "term_sums": env.term_sums,
        "actions": env.actions, "last_actions": env.last_actions, "default_q": env.default_joint_pos,
        "friction": t(env.sim.model.geom_friction), "solref": t(env.sim.model.geom_solref),
        "push_timer": t(r.push_timer), "start_seg": t(env.sampler.world_start_seg),
    }  # fmt: skip
    out.update({f"ref.{k}": v for k, v in env.ref.torch().items()})
    return {k: v.clone() for k, v in out.items()}


def test_same_trajectories_as_the_previous_path(motion_dir):  # noqa: F811
    """Same seed and actions: dones and the physics state agree bit for bit (the kinematics refresh feeds
    no physics), rewards, episode sums and observations to float32 rounding (both paths refresh the
    kinematics before the rewards: the fused kernel and mujoco-warp's passes sum in other orders)."""
    fast, old = _make(motion_dir), _make(motion_dir, fast_reset=False)
    assert fast.cfg.fast_reset and not old.cfg.fast_reset
    gen = torch.Generator().manual_seed(1)
    dones_seen = 0
    for step in range(40):
        act = 2.0 * torch.randn(NUM_WORLDS, fast.num_actions, generator=gen)
        (obs_f, rew_f, done_f, _), (obs_o, rew_o, done_o, _) = fast.step(act), old.step(act)
        assert torch.equal(done_f, done_o), step
        torch.testing.assert_close(rew_f, rew_o, atol=1e-5, rtol=1e-5, msg=f"reward at step {step}")
        sf, so = _state(fast), _state(old)
        for k in ("qpos", "qvel", "clip", "time", "duration", "length", "actions", "friction"):
            assert torch.equal(sf[k], so[k]), (step, k)
        torch.testing.assert_close(sf["term_sums"], so["term_sums"], atol=1e-5, rtol=1e-5, msg=f"step {step}")
        for k in ("policy", "critic"):
            torch.testing.assert_close(obs_f[k], obs_o[k], atol=1e-5, rtol=1e-5, msg=f"{k} at step {step}")
        for f in ("xpos", "xquat", "xipos", "subtree_com", "cvel"):
            a, b = (wp.to_torch(getattr(e.sim.data, f)) for e in (fast, old))
            torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-5, msg=f"{f} at step {step}")
        dones_seen += int(done_f.sum())
    assert dones_seen > 0, "large random actions must end some episodes"


def test_reset_writes_only_the_reset_worlds(motion_dir):  # noqa: F811
    """The reset itself (sampler, buffers, randomisation, reference, reset state) leaves every other world's
    rows bit-identical; reset worlds start a fresh episode."""
    env = _make(motion_dir)
    gen = torch.Generator().manual_seed(2)
    for _ in range(3):
        env.step(0.5 * torch.randn(NUM_WORLDS, env.num_actions, generator=gen))
    mask = torch.tensor([0, 1, 0, 0, 1, 0, 0, 1], dtype=torch.bool)
    env.term_sums.fill_(1.0)
    env.actions[mask] = float("nan")  # a diverged world's actions: cleared by a store, not a multiply
    before = _state(env)
    env.reset_mask.copy_(mask)
    env.failed.copy_(mask)
    with wp.ScopedDevice(env.wp_device):
        env._reinit_worlds(record=True, sample=True)
    after = _state(env)
    for k in before:
        assert torch.equal(after[k][~mask], before[k][~mask]), k
    assert not torch.equal(after["qpos"][mask], before["qpos"][mask])
    assert (after["length"][mask] == 0).all() and (after["term_sums"][mask] == 0).all()
    assert (after["actions"][mask] == 0).all() and (after["last_actions"][mask] == 0).all()
    torch.testing.assert_close(after["duration"], env.clip_durations[env.clip_id])
