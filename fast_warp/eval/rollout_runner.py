"""Batched evaluation of our policies in ``TrackingEnv``: one world per motion (or per segment).

Evaluation physics: no randomisation, no observation noise, the adaptive sampler off, episodes as
long as the longest clip, and the protocol's terminations. Every world starts in the reference state
of its (clip, start time) and plays it to the end of its segment; after each ``env.step`` the
frame's errors of still-tracking worlds go into a ``MetricAccumulator`` on the env's device (no
host sync per step). The env resets a world inside ``step`` when it fails or reaches its clip's
last frame, so that terminal frame is not measured (the CPU harness does the same).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
import warp as wp
from tqdm import tqdm

from fast_warp.env.config import EnvConfig
from fast_warp.env.tracking import TrackingEnv
from fast_warp.eval.metrics import FrameSample, MetricAccumulator, combine_segments
from fast_warp.eval.policies import Policy


@dataclass
class Plan:
    """World jobs: clip index, start time (s), policy steps; and the motion each job belongs to."""

    clip: np.ndarray
    start: np.ndarray
    steps: np.ndarray


def make_plan(clip_length: np.ndarray, fps: float, segment_s: float | None = None) -> Plan:
    """Whole clips, or cuts of ``segment_s`` seconds (the last one shorter)."""
    clips, starts, steps = [], [], []
    for m, length in enumerate(np.asarray(clip_length)):
        total = int(length) - 1
        seg = total if not segment_s else max(1, int(round(segment_s * fps)))
        for s in range(0, max(total, 1), seg):
            clips.append(m), starts.append(s / fps), steps.append(max(min(seg, total - s), 1))
    return Plan(np.array(clips), np.array(starts, np.float64), np.array(steps))


def eval_env_config(
    base: EnvConfig, motions: str, protocol: str, num_worlds: int, device: str | None
) -> EnvConfig:
    """``base`` set up for evaluation: no randomisation, observation noise, episode time-out or
    adaptive sampling; ``protocol``'s terminations.
    """
    return dataclasses.replace(
        base,
        motions=motions,
        num_worlds=num_worlds,
        device=device,
        randomize=False,
        obs_noise=False,
        termination_protocol=protocol,
        episode_length_s=1.0e6,  # no episode time-out: worlds stop at their clip's end or segment end
        sampler=dataclasses.replace(base.sampler, enabled=False),
    )


def reset_worlds_to(env: TrackingEnv, clip_id: torch.Tensor, motion_time: torch.Tensor) -> None:
    """Put every world in the reference state of (clip, time), noise-free, and refresh observations."""
    if hasattr(env, "reset_to"):
        env.reset_to(clip_id, motion_time)
        return
    # Until TrackingEnv offers reset_to: reset, then re-initialise with the chosen clips and times
    # through the env's own kernels (same sequence as its _reset_masked, without the sampler).
    import mujoco_warp as mjw

    from fast_warp.kernels.reference import lookup_reference

    env.reset()
    env.clip_id.copy_(clip_id.to(env.clip_id.dtype))
    env.motion_time.copy_(motion_time.to(env.motion_time.dtype))
    env.actions.zero_(), env.last_actions.zero_(), env.episode_length_buf.zero_()
    sim, d, r = env.sim, env.sim.data, env.ref
    with wp.ScopedDevice(env.wp_device):
        lookup_reference(env.motions, env.wp_clip_id, env.wp_motion_time, env.origin, d.xpos, d.xquat, r)
        everyone = wp.from_torch(torch.ones(env.num_envs, dtype=torch.bool, device=env.device))
        env.randomizer.reset_state(
            everyone,
            r.body_pos_w,
            r.body_quat_w,
            r.body_lin_vel_w,
            r.body_ang_vel_w,
            r.joint_pos,
            r.joint_vel,
            d.qpos,
            d.qvel,
            noise=False,
        )
        mjw.kinematics(sim.model, d)
        mjw.com_pos(sim.model, d)
        mjw.com_vel(sim.model, d)
        env._measure_kinematic()
        env._observe()


def frame_sample(env: TrackingEnv) -> FrameSample:
    """Zero-copy views of the env's robot and reference quantities for the metrics."""
    t, r, c = wp.to_torch, env.ref, env.contacts
    return FrameSample(
        body_pos=env.sim.xpos[:, 1:],
        ref_body_pos=t(r.body_pos_w),
        joint_pos=env.sim.joint_pos,
        ref_joint_pos=t(r.joint_pos),
        root_lin_vel=t(env.body_lin_vel)[:, 1],
        ref_root_lin_vel=t(r.body_lin_vel_w)[:, 0],
        foot_contact=t(c.foot_contact),
        foot_speed_xy=t(c.foot_slip),
        com=t(env.com),
        cop=t(c.cop),
        cop_valid=t(c.cop_valid),
    )


CHECK_EVERY = 10  # policy steps between checks whether any world of the batch is still tracking


@dataclass
class EnvEvalResult:
    """Raw outcome of ``evaluate_in_env``: per-motion metric arrays, names, frame totals, trajectories."""

    per_motion: dict[str, np.ndarray]
    names: list[str]
    frames_total: np.ndarray  # per motion: reference frames that could have been tracked
    trajectories: dict[str, np.ndarray] | None  # (W, T, ...) per job, if recorded
    nonfinite_actions: int = 0  # world-steps whose action held NaN/inf (the env zeroes and resets them)


@torch.no_grad()
def evaluate_in_env(
    policy: Policy | None,
    env: TrackingEnv,
    segment_s: float | None = None,
    record: bool = False,
    make_policy=None,
    progress: str | None = None,
    before_batch: Callable[[], None] | None = None,
) -> EnvEvalResult:
    """Run every job of the plan in batches of ``env.num_envs`` worlds; per-motion metrics.

    ``make_policy(env)`` builds the policy once the env exists (checkpoints need its observations).
    ``progress``: label of a tqdm bar over the policy steps (evaluations take minutes on a CPU).
    ``before_batch()`` runs before each batch's worlds are reset (e.g. to restart a noise stream, so
    that every policy meets the same draws whatever the length of the batches before).
    """
    policy = policy or make_policy(env)
    lib, n, dev = env.motions, env.num_envs, env.device
    plan = make_plan(lib.host["clip_length"], lib.fps, segment_s)
    jobs = len(plan.clip)
    per_world = {}
    traj: dict[str, list] = {}
    nonfinite = torch.zeros((), dtype=torch.long, device=dev)
    batch_steps = [int(plan.steps[b0 : b0 + n].max()) for b0 in range(0, jobs, n)]
    bar = tqdm(total=sum(batch_steps), desc=progress, unit="step", leave=False, disable=progress is None)
    for b0, todo in zip(range(0, jobs, n), batch_steps, strict=True):
        idx = np.arange(b0, min(b0 + n, jobs))
        pad = np.concatenate([idx, np.full(n - len(idx), idx[-1])])
        clip = torch.as_tensor(plan.clip[pad], dtype=torch.int32, device=dev)
        start = torch.as_tensor(plan.start[pad], dtype=torch.float32, device=dev)
        steps = torch.as_tensor(plan.steps[pad], device=dev)
        live = torch.arange(n, device=dev) < len(idx)
        if before_batch is not None:
            before_batch()
        reset_worlds_to(env, clip, start)
        policy.reset(torch.ones(n, dtype=torch.bool, device=dev))
        acc = MetricAccumulator(n, dev)
        acc.end_step(torch.zeros_like(live), ~live)  # padding worlds never count
        obs, frames = env.get_observations(), []
        for k in range(todo):
            bar.update()
            actions = policy.act(obs)
            nonfinite += (~torch.isfinite(actions).all(dim=1) & live).sum()
            obs, _, dones, extras = env.step(actions)
            dones = dones.bool()
            time_out = extras["time_outs"].bool()
            acc.update(frame_sample(env), active=~dones)
            if record:
                frames.append(_snapshot(env))
            reason = wp.to_torch(env.terminations.reason)
            acc.end_step(dones & ~time_out, time_out | (k + 1 >= steps), reason)
            # Stop once every world has failed or finished (one host sync every CHECK_EVERY steps);
            # the recorded frames are padded by repeating the last one.
            if (k + 1) % CHECK_EVERY == 0 and not bool(acc.active.any()):
                bar.update(todo - k - 1)
                break
        res = acc.result()
        for key, v in res.items():
            per_world.setdefault(key, []).append(v[: len(idx)])
        if record:
            for key in frames[0]:
                traj.setdefault(key, []).append(
                    torch.stack([f[key] for f in frames], 1)[: len(idx)].cpu().numpy()
                )
    bar.close()
    per_world = {k: np.concatenate(v) for k, v in per_world.items()}
    per_motion = combine_segments(per_world, plan.clip, lib.num_clips)
    # Measurable frames: every step of every job, but the clip's last frame (reset by the env).
    frames_total = np.bincount(plan.clip, weights=plan.steps, minlength=lib.num_clips).astype(np.int64) - 1
    trajectories = {k: _pad_cat(v) for k, v in traj.items()} if record else None
    return EnvEvalResult(per_motion, list(lib.names), frames_total, trajectories, int(nonfinite))


def _snapshot(env: TrackingEnv) -> dict[str, torch.Tensor]:
    t = wp.to_torch
    return {
        "qpos": env.sim.qpos.clone(),
        "body_pos_w": env.sim.xpos[:, 1:].clone(),
        "body_quat_w": env.sim.xquat[:, 1:].clone(),
        "ref_body_pos_w": t(env.ref.body_pos_w).clone(),
        "ref_body_quat_w": t(env.ref.body_quat_w).clone(),
        "ref_qpos": torch.cat(
            [t(env.ref.body_pos_w)[:, 0], t(env.ref.body_quat_w)[:, 0], t(env.ref.joint_pos)], 1
        ),
        "com_w": t(env.com).clone(),
        "cop_w": t(env.contacts.cop).clone(),
        "contact": t(env.contacts.foot_contact).clone(),
    }


def _pad_cat(chunks: list[np.ndarray]) -> np.ndarray:
    """Concatenate (w, T_i, ...) chunks along worlds, padding shorter T by repeating the last frame."""
    t = max(c.shape[1] for c in chunks)
    pads = [np.concatenate([c, np.repeat(c[:, -1:], t - c.shape[1], 1)], 1) for c in chunks]
    return np.concatenate(pads, 0)
