"""randomization.action_delay_ms in TrackingEnv (CPU): every physics substep sees the held target until
the world's delay, then the step's new one; a reset holds the reset pose; off by default and with
randomize false; refused where the backend cannot act between substeps."""

from __future__ import annotations

import dataclasses

import numpy as np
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


def _record_substeps(env: TrackingEnv) -> list[torch.Tensor]:
    """The ctrl each physics substep steps with (wraps the sim's before_substep hook)."""
    seen, apply = [], env.sim.before_substep

    def record(k: int) -> None:
        apply(k)
        seen.append(env.sim.ctrl.clone())

    env.sim.before_substep = record
    return seen


def test_substeps_hold_the_previous_target_until_the_delay(motion_dir):  # noqa: F811
    env = TrackingEnv(_cfg(motion_dir, (0.0, 20.0)))
    delay = wp.to_torch(env.action_delay.delay).clone()
    assert int(delay.min()) >= 0 and int(delay.max()) <= 4
    held = env.sim.qpos[:, 7:].clone()  # after the reset: the reset pose is held
    seen = _record_substeps(env)
    g = torch.Generator().manual_seed(0)
    for _ in range(3):
        actions = 0.5 * torch.randn(NUM_WORLDS, 29, generator=g)
        seen.clear()
        _, _, dones, _ = env.step(actions)
        new = env.default_joint_pos + env.action_scale * env.actions  # this step's target (float64 check)
        for k, ctrl in enumerate(seen):
            late = (k < delay).unsqueeze(1)
            expect = torch.where(late, held, new.to(ctrl.dtype))
            torch.testing.assert_close(ctrl, expect, rtol=0, atol=1e-6)
        assert len(seen) == env.cfg.sim.substeps
        if bool(dones.any()):  # a reset draws new delays and holds the reset pose for those worlds
            pytest.skip("a world reset in the first steps; the per-step check above covered the others")
        held = new.to(held.dtype)


def test_off_by_default_and_without_randomisation(motion_dir):  # noqa: F811
    plain = TrackingEnv(_cfg(motion_dir, (0.0, 0.0)))
    assert plain.action_delay is None and plain.sim.before_substep is None
    off = TrackingEnv(_cfg(motion_dir, (0.0, 20.0), randomize=False))
    assert off.action_delay is None and off.sim.before_substep is None
    with pytest.raises(ValueError, match="not a multiple of the 5 ms timestep"):
        TrackingEnv(_cfg(motion_dir, (0.0, 7.0)))


def test_a_whole_step_of_delay_changes_the_motion(motion_dir):  # noqa: F811
    """With d = 4 substeps (20 ms) every target acts one step late: the trajectory differs from d = 0."""
    a, b = TrackingEnv(_cfg(motion_dir, (20.0, 20.0))), TrackingEnv(_cfg(motion_dir, (0.0, 0.0)))
    assert np.all(wp.to_torch(a.action_delay.delay).numpy() == 4)
    torch.testing.assert_close(a.sim.qpos, b.sim.qpos, rtol=0, atol=0)  # the same reset
    actions = 0.8 * torch.ones(NUM_WORLDS, 29)
    a.step(actions), b.step(actions)
    moved_a = (a.sim.qpos[:, 7:] - b.sim.qpos[:, 7:]).abs().max()
    assert moved_a > 1e-3


def test_newton_backend_refuses_the_delay(motion_dir):  # noqa: F811
    pytest.importorskip("newton")
    with pytest.raises(ValueError, match="backend 'newton' cannot change the PD target between substeps"):
        TrackingEnv(_cfg(motion_dir, (0.0, 20.0), backend="newton"))
