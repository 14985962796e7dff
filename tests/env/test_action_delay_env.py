"""randomization.action_delay_ms in TrackingEnv (CPU): every physics substep sees the held target until
the world's delay, then the step's new one; a reset holds the reset pose; off by default and with
randomize false; refused where the backend cannot act between substeps."""

from __future__ import annotations

import dataclasses

import pytest
import torch
import warp as wp

from fast_warp.env import EnvConfig, TrackingEnv

from .test_tracking_env import NUM_WORLDS, motion_dir  # noqa: F401  (module fixture)


def _cfg(motion_dir, delay_ms, **kw) -> EnvConfig:  # noqa: F811
    cfg = EnvConfig(num_worlds=NUM_WORLDS, device="cpu", motions=str(motion_dir), seed=3, **kw)
    return dataclasses.replace(
        cfg, randomization=dataclasses.replace(cfg.randomization, action_delay_ms=delay_ms)
    )


def _record_substeps(env: TrackingEnv) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """(the step's new target, the ctrl it steps with) at each physics substep: wraps the sim's hook."""
    seen, apply = [], env.sim.before_substep
    target_new = wp.to_torch(env.action_delay.target_new)

    def record(k: int) -> None:
        apply(k)
        seen.append((target_new.clone(), env.sim.ctrl.clone()))

    env.sim.before_substep = record
    return seen


def test_substeps_hold_the_previous_target_until_the_delay(motion_dir):  # noqa: F811
    """Per substep k: the held target while k < d, then the new one; the new one is the step's
    default + scale · action; a world reset mid-rollout holds its reset pose with a fresh delay."""
    env = TrackingEnv(_cfg(motion_dir, (0.0, 20.0)))
    held = env.sim.qpos[:, 7:].clone()  # after the reset: the reset pose is held
    seen = _record_substeps(env)
    g = torch.Generator().manual_seed(0)
    for step in range(4):
        delay = wp.to_torch(env.action_delay.delay).clone()
        assert int(delay.min()) >= 0 and int(delay.max()) <= 4
        actions = 0.5 * torch.randn(NUM_WORLDS, 29, generator=g)
        if step == 2:
            actions[1] = float("nan")  # world 1 diverges: zeroed this step, reset at its end
        default = env.default_joint_pos.clone()  # this episode's (randomised) default pose
        seen.clear()
        _, _, dones, _ = env.step(actions)
        assert len(seen) == env.cfg.sim.substeps
        clean = torch.nan_to_num(actions, nan=0.0)
        new = (default.double() + env.action_scale.double() * clean.double()).float()  # float64 check
        for k, (target, ctrl) in enumerate(seen):
            torch.testing.assert_close(target, new, rtol=0, atol=1e-6)
            expect = torch.where((k < delay).unsqueeze(1), held, new)
            torch.testing.assert_close(ctrl, expect, rtol=0, atol=1e-6)
        held = torch.where(dones.unsqueeze(1), env.sim.qpos[:, 7:], new)  # reset worlds: their reset pose
        if step == 2:
            assert bool(dones[1])


def test_a_whole_step_of_delay_is_the_undelayed_env_one_step_behind(motion_dir):  # noqa: F811
    """d = 4 substeps (20 ms): every target acts one policy step late, i.e. the env without delay fed
    [hold the reset pose, a0, a1, ...]; d = 0 is the env without delay, bit for bit."""
    late, now = TrackingEnv(_cfg(motion_dir, (20.0, 20.0))), TrackingEnv(_cfg(motion_dir, (0.0, 0.0)))
    zero = TrackingEnv(_cfg(motion_dir, (0.0, 0.0)))
    assert torch.all(wp.to_torch(late.action_delay.delay) == 4)
    torch.testing.assert_close(late.sim.qpos, now.sim.qpos, rtol=0, atol=0)  # the same reset
    hold = (now.sim.qpos[:, 7:] - now.default_joint_pos) / now.action_scale  # the action that holds it
    g = torch.Generator().manual_seed(1)
    actions = [0.5 * torch.randn(NUM_WORLDS, 29, generator=g) for _ in range(3)]
    for a_late, a_now in zip(actions, [hold, *actions[:-1]], strict=True):
        late.step(a_late)
        now.step(a_now)
        zero.step(a_late)
        torch.testing.assert_close(late.sim.qpos, now.sim.qpos, rtol=0, atol=1e-4)
    assert (late.sim.qpos - zero.sim.qpos).abs().max() > 1e-2  # and the delay did change the motion


def test_off_by_default_and_without_randomisation(motion_dir):  # noqa: F811
    plain = TrackingEnv(_cfg(motion_dir, (0.0, 0.0)))
    assert plain.action_delay is None and plain.sim.before_substep is None
    off = TrackingEnv(_cfg(motion_dir, (0.0, 20.0), randomize=False))
    assert off.action_delay is None and off.sim.before_substep is None
    with pytest.raises(ValueError, match="not a multiple of the 5 ms timestep"):
        TrackingEnv(_cfg(motion_dir, (0.0, 7.0)))


def test_newton_backend_refuses_the_delay(motion_dir):  # noqa: F811
    pytest.importorskip("newton")
    with pytest.raises(ValueError, match="backend 'newton' cannot change the PD target between substeps"):
        TrackingEnv(_cfg(motion_dir, (0.0, 20.0), backend="newton"))
