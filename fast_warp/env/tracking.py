"""The FAST motion-tracking environment: N G1 worlds on MuJoCo-Warp as an rsl-rl ``VecEnv``.

One ``step(actions)`` = PD targets q* = q̂ + α·a → 4 physics substeps → kinematics of every
world's post-step qpos/qvel (one fused kernel, ``kernels.kinematics``: after ``mjw.step`` Data holds
the kinematics of the last substep's start) → task kernels on that state (reference advance, body
velocities, CoM, contacts/CoP, terminations, rewards with the CoM-aware weight) → automatic reset
of finished worlds (adaptive sampler, reference-state initialisation with noise, per-world
randomisation, pushes re-armed; kernels that exit early outside the reset mask) → kinematics of
the reset worlds only (same kernel, masked) → observations written straight into the policy's
buffers. Rewards, terminations and observations of a step thus read one kinematic state. Every
array lives on the device; torch tensors alias Warp memory (``wp.from_torch``/``wp.to_torch``);
nothing in the step syncs with the host or loops over worlds in Python.

The step is split in two (issue 5): ``_step_device`` is everything that touches only persistent
device buffers, with launch arguments that never change (random streams read device counters,
torch ops write in place or into preallocated ``out=`` buffers); on CUDA with
``EnvConfig.capture_graph`` it runs eagerly once (warm-up: the first step), is captured as ONE
CUDA graph (physics included: ``BatchedSim.step(graph=False)``, no nested graph) and replayed with
``wp.capture_launch`` from then on. The thin host part around it copies the incoming actions into
the persistent buffer, runs the sampler's ``update()`` cadence (every K steps, eagerly between
replays, with its ``pre_update`` hook), builds ``extras``/log from persistent buffers and copies
the observations out. On the CPU the same ``_step_device`` runs eagerly.
"""

from __future__ import annotations

import inspect
import warnings
from dataclasses import replace

import mujoco_warp as mjw
import numpy as np
import torch
import warp as wp
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from fast_warp import robot
from fast_warp.env.config import EnvConfig
from fast_warp.kernels.action_delay import ActionDelay, delay_substeps
from fast_warp.kernels.body_state import compute_body_velocities
from fast_warp.kernels.com import compute_com
from fast_warp.kernels.contacts import ContactSensor
from fast_warp.kernels.kinematics import body_kinematics, check_supported
from fast_warp.kernels.observations import (
    ObservationWriter,
    ObsInputs,
    actor_layout,
    critic_layout,
    layout_dim,
    layout_to_json,
)
from fast_warp.kernels.randomization import DomainRandomizer, advance_counter, make_counter
from fast_warp.kernels.reference import ReferenceState, lookup_reference
from fast_warp.kernels.rewards import REWARD_TERMS, T_TERMINATION, RewardComputer, RewardInputs
from fast_warp.kernels.sampler import AdaptiveSampler
from fast_warp.kernels.terminations import TerminationChecker, TerminationConfig, TerminationInputs
from fast_warp.motions.library import MotionLibrary
from fast_warp.motions.sets import load_motions
from fast_warp.sim.backend import make_sim
from fast_warp.sim.scene import FOOT_GEOM_RE, geom_ids

SUCCESS_DECAY = 0.99  # per step: the logged success rate averages the last ~100 steps' episodes


@wp.kernel
def reset_buffers_kernel(
    mask: wp.array(dtype=wp.bool),
    clip_durations: wp.array(dtype=float),
    clip_id: wp.array(dtype=int),
    # out
    world_duration: wp.array(dtype=float),
    episode_length: wp.array(dtype=wp.int32),
    term_sums: wp.array2d(dtype=float),
    actions: wp.array2d(dtype=float),
    last_actions: wp.array2d(dtype=float),
):
    """Per world in mask: the new clip's duration, a zero episode length, episode sums and actions."""
    w = wp.tid()
    if not mask[w]:
        return
    world_duration[w] = clip_durations[clip_id[w]]
    episode_length[w] = 0
    for k in range(term_sums.shape[1]):
        term_sums[w, k] = 0.0  # a store, not a multiply by a keep mask: NaN·0 would stay NaN
    for k in range(actions.shape[1]):
        actions[w, k] = 0.0
        last_actions[w, k] = 0.0


def _torch_allocations(device: torch.device) -> int:
    """Blocks torch's CUDA caching allocator has handed out so far (a counter; no sync)."""
    return int(torch.cuda.memory_stats(device).get("allocation.all.allocated", 0))


class TrackingEnv(VecEnv):
    """Batched G1 motion tracking (FAST). See the module docstring for the step."""

    def __init__(self, cfg: EnvConfig | None = None, motions: MotionLibrary | list | None = None):
        # resolved(): the nested configs carry this config's world count, device, seeds and com_aware
        # (EnvConfig.DERIVED), also after in-place edits; each component gets its nested config as is.
        self.cfg = cfg = (cfg or EnvConfig()).resolved()
        if cfg.num_worlds < 1:
            raise ValueError(f"num_worlds must be >= 1, got {cfg.num_worlds}")
        if not isinstance(motions, MotionLibrary) and not motions:
            # None or []: cfg.motions, read before the simulator is built (and its kernels compiled), so a
            # missing or bad motion source fails in seconds
            motions = load_motions(cfg.motions, cfg.motion_root)
        self.sim = sim = make_sim(cfg.sim, cfg.backend)
        if abs(sim.dt - cfg.rewards.dt) > 1e-9:
            raise ValueError(f"backend {cfg.backend!r}: policy step {sim.dt} s, not timestep × substeps")
        self.wp_device = sim.device
        self.device = torch.device("cuda", sim.device.ordinal) if sim.device.is_cuda else torch.device("cpu")
        if sim.device.is_cuda:
            # One stream for Warp and torch: the step mixes Warp kernels with torch ops on the same
            # buffers, so they must be ordered; Warp's stream (not the legacy default stream) also
            # allows the physics graph capture.
            torch.cuda.set_stream(wp.stream_to_torch(sim.device.stream))
        if not isinstance(motions, MotionLibrary):  # a list of Motion: onto the simulator's device
            motions = MotionLibrary(motions, str(sim.device))
        self.motions = motions
        n = self.num_envs = cfg.num_worlds
        self.num_actions = robot.NUM_JOINTS
        self.dt = sim.dt
        self.max_episode_length = int(round(cfg.episode_length_s / self.dt))
        self.step_count = 0  # host mirror of step_counter (the device counter the step reads)

        dev, f32 = self.device, torch.float32
        zeros = lambda *shape, dtype=f32: torch.zeros(*shape, dtype=dtype, device=dev)  # noqa: E731
        self.actions, self.last_actions = zeros(n, 29), zeros(n, 29)
        self.action_in = zeros(n, 29)  # step(actions) copies here first: the graph reads fixed buffers
        self._scaled_actions = zeros(n, 29)  # α·a, the ctrl computation's preallocated temporary
        self.default_joint_pos = torch.as_tensor(robot.DEFAULT_JOINT_POS, dtype=f32, device=dev).repeat(n, 1)
        self.action_scale = torch.as_tensor(robot.ACTION_SCALE, dtype=f32, device=dev)
        self.clip_id, self.motion_time = zeros(n, dtype=torch.int32), zeros(n)
        self.clip_durations = torch.as_tensor(self.motions.durations, dtype=f32, device=dev)
        self.world_duration = zeros(n)  # duration of each world's clip, refreshed at reset
        self._episode_length = zeros(n, dtype=torch.int32)  # see the episode_length_buf property
        self.reset_mask, self.failed = zeros(n, dtype=torch.bool), zeros(n, dtype=torch.bool)
        self.dones = zeros(n, dtype=torch.bool)
        self.obs_actor, self.obs_critic = (
            zeros(n, layout_dim(actor_layout(cfg.actor_obs, cfg.com_aware))),
            zeros(n, layout_dim(critic_layout(cfg.com_aware))),
        )
        self.term_sums = zeros(n, len(REWARD_TERMS))  # per-episode sums for Episode_Reward/*
        self._done_term_sums = zeros(n, len(REWARD_TERMS))  # term_sums of the finished worlds, pre-reset
        self.nan_resets = zeros((), dtype=torch.long)
        self._succ, self._eps = zeros(()), zeros(())
        self._ep_term_acc, self._ep_count = zeros(len(REWARD_TERMS)), zeros(())  # smoothed Episode_Reward/*
        self._reset_rows = self.reset_mask.unsqueeze(1)  # (N, 1) view for row-wise masked fills
        if cfg.fast_reset:
            check_supported(self.sim.mjm)  # the fused kinematics covers free/slide/hinge joints

        with wp.ScopedDevice(sim.device):
            self._build_kernels()
        # One graph for the whole step on CUDA; a backend whose step() cannot skip its own graph
        # (no ``graph`` argument) keeps the eager step, as the CPU does.
        self._sim_graph_arg = "graph" in inspect.signature(sim.step).parameters
        self.use_graph = bool(sim.device.is_cuda and cfg.capture_graph and self._sim_graph_arg)
        self._graph = None
        if cfg.randomize:
            everyone = wp.from_torch(torch.ones(n, dtype=torch.bool, device=dev))
            self.randomizer.randomize_com(everyone, sim.model.body_ipos)  # startup: needs set_const
            sim.set_const()
        self.reset()

    # ------------------------------------------------------------------------------- setup
    def _build_kernels(self) -> None:
        cfg, sim, n = self.cfg, self.sim, self.num_envs
        if cfg.randomize and sim.model.geom_friction.shape[0] != n:
            raise ValueError(
                "randomize=True needs per-world model fields (SimConfig.per_world_model=True): "
                f"geom_friction has {sim.model.geom_friction.shape[0]} row(s) for {n} worlds"
            )
        self.body_lin_vel = wp.zeros((n, sim.mjm.nbody), dtype=wp.vec3)
        self.body_ang_vel = wp.zeros((n, sim.mjm.nbody), dtype=wp.vec3)
        self.com = wp.zeros(n, dtype=wp.vec3)
        # The reward's "undesired self-contacts" count robot-robot contacts only (paper, BeyondMimic).
        self.contacts = ContactSensor(sim.mjm, n, sim.device, self_only=True)
        self.ref = ReferenceState.zeros(n, sim.device)
        self.origin = wp.zeros(n, dtype=wp.vec3)
        rewards_cfg = cfg.rewards
        self.rewards = RewardComputer(rewards_cfg, sim.mjm, n, sim.device)
        term_cfg = TerminationConfig.from_protocol(cfg.termination_protocol)
        self.terminations = TerminationChecker(
            term_cfg, n, sim.device, dt=self.dt, max_episode_length=self.max_episode_length
        )
        self.sampler = AdaptiveSampler(
            self.motions.host["clip_length"],
            self.motions.fps,
            n,
            cfg.sampler,
            sim.device,
        )
        self.randomizer = DomainRandomizer(
            n,
            geom_ids(sim.mjm, FOOT_GEOM_RE),
            sim.mjm.body_ipos[robot.body_index(robot.ANCHOR_BODY) + 1],
            sim.mjm.jnt_range[1:],
            # randomize=False switches every randomisation off, pushes included
            replace(cfg.randomization, pushes=cfg.randomization.pushes and cfg.randomize),
            sim.device,
        )
        self.action_delay = self._make_action_delay()
        w = wp.from_torch
        self.wp_actions, self.wp_last_actions = w(self.actions), w(self.last_actions)
        self.wp_default_joint_pos = w(self.default_joint_pos)
        self.wp_clip_id, self.wp_motion_time = w(self.clip_id), w(self.motion_time)
        self.wp_episode_length = w(self._episode_length)
        self.wp_world_duration = w(self.world_duration)
        self.wp_reset_mask, self.wp_failed = w(self.reset_mask), w(self.failed)
        self.wp_term_sums, self.wp_clip_durations = w(self.term_sums), w(self.clip_durations)
        d, c = sim.data, self.contacts
        # Bound once: the step (and its CUDA graph) reads these persistent buffers.
        self.reward_inputs = RewardInputs(
            d.qpos, d.xpos, d.xquat, self.body_lin_vel, self.body_ang_vel, self.com, c.cop, c.foot_contact,
            c.undesired_count, self.wp_actions, self.wp_last_actions, self.terminations.terminated,
        )  # fmt: skip
        self.termination_inputs = TerminationInputs(
            d.qpos,
            d.qvel,
            d.xpos,
            d.xquat,
            self.wp_motion_time,
            self.wp_world_duration,
            self.wp_episode_length,
        )
        self.wp_obs_actor, self.wp_obs_critic = w(self.obs_actor), w(self.obs_critic)
        self.step_counter = make_counter(sim.device)  # env steps, on the device: the actor-noise stream
        t = wp.to_torch  # views of kernel outputs, made once (the step must not rebuild them)
        term, rew = self.terminations, self.rewards
        self._terminated, self._time_out, self._nonfinite = t(term.terminated), t(term.time_out), t(term.nan)
        self._reward, self._terms, self._w_track = t(rew.reward), t(rew.terms), t(rew.w_track)
        self._termination_term = self._terms[:, T_TERMINATION]
        scale = self.dt if rewards_cfg.scale_by_dt else 1.0
        self._nonfinite_reward = float(rewards_cfg.w_termination * scale)  # all a diverged world earns
        # Buffers of the action/reward finiteness guard (the captured step must not allocate).
        self._abs_actions, self._finite_actions = torch.empty_like(self.actions), torch.empty_like(self.dones)
        self._finite_elems = torch.empty_like(self.actions, dtype=torch.bool)
        self._bad_actions, self._bad_rewards = torch.empty_like(self.dones), torch.empty_like(self.dones)
        self._abs_rewards = torch.empty_like(self._reward)
        c = self.contacts
        self._contact_outputs = [t(a) for a in (c.foot_force, c.foot_contact, c.foot_slip, c.cop)]
        d, r, c = sim.data, self.ref, self.contacts
        inputs = ObsInputs(
            qpos=d.qpos, qvel=d.qvel, xpos=d.xpos, xquat=d.xquat,
            body_lin_vel=self.body_lin_vel, body_ang_vel=self.body_ang_vel, com=self.com, cop=c.cop,
            contact=c.foot_contact, last_action=self.wp_actions, default_joint_pos=self.wp_default_joint_pos,
            ref_joint_pos=r.joint_pos, ref_joint_vel=r.joint_vel, ref_body_pos=r.body_pos_w,
            ref_body_quat=r.body_quat_w, ref_body_lin_vel=r.body_lin_vel_w, ref_body_ang_vel=r.body_ang_vel_w,
            ref_com=r.com_w, ref_cop=r.cop_w, ref_contact=r.contact,
        )  # fmt: skip
        # com_aware=False (the w.o. CoM ablation) also drops the CoM/CoP observations (COM_TERMS)
        self.observer = ObservationWriter(
            inputs, cfg.noise, seed=cfg.seed, actor_obs=cfg.actor_obs, com_obs=cfg.com_aware
        )

    @property
    def episode_length_buf(self) -> torch.Tensor:
        """Steps into the current episode (N,) int32; the kernels read this very buffer."""
        return self._episode_length

    @episode_length_buf.setter
    def episode_length_buf(self, value: torch.Tensor) -> None:
        # rsl-rl assigns a new tensor (init_at_random_ep_len): copy it in, keep the buffer.
        self._episode_length.copy_(value)

    @property
    def obs_layouts(self) -> dict[str, str]:
        """Observation layouts (JSON) of the policy and critic groups, stored with every policy."""
        return {
            "policy": layout_to_json(self.observer.actor_layout),
            "critic": layout_to_json(self.observer.critic_layout),
        }

    # ---------------------------------------------------------------------------- VecEnv
    def get_observations(self) -> TensorDict:
        """Actor (``policy``) and critic observations, (num_envs, dim) each, cloned so the next step can't
        alias them.
        """
        # Copies: the kernels rewrite the buffers in place next step, while rsl-rl keeps this
        # step's observations until after env.step() (rollout storage).
        return TensorDict(
            {"policy": self.obs_actor.clone(), "critic": self.obs_critic.clone()}, batch_size=[self.num_envs]
        )

    def reset(self) -> TensorDict:
        """Reset every world (the runner never calls this: build the env, then hand it over)."""
        self.reset_mask.fill_(True)
        self.failed.fill_(False)
        self.episode_length_buf.zero_()
        with wp.ScopedDevice(self.wp_device):
            self._reset_masked(record=False)
            self._observe()
        return self.get_observations()

    def reset_to(self, clip_ids: torch.Tensor, times: torch.Tensor | None = None) -> TensorDict:
        """Reset every world to a given clip and time (evaluation: world i plays clip_ids[i] from t).

        Later resets (after a world's episode ends) go back to the sampler as usual.
        """
        n = self.num_envs
        clip_ids = torch.as_tensor(clip_ids, device=self.device)
        if clip_ids.shape != (n,):
            raise ValueError(f"clip_ids must have shape ({n},), got {tuple(clip_ids.shape)}")
        if int(clip_ids.min()) < 0 or int(clip_ids.max()) >= self.motions.num_clips:
            raise ValueError(f"clip_ids must lie in [0, {self.motions.num_clips})")
        self.clip_id.copy_(clip_ids.to(torch.int32))
        self.motion_time.copy_(torch.zeros(n, device=self.device) if times is None else times)
        self.reset_mask.fill_(True)
        self.failed.fill_(False)
        with wp.ScopedDevice(self.wp_device):
            self.sampler.assign(self.wp_reset_mask, self.wp_clip_id, self.wp_motion_time)
            self._reset_masked(record=False, sample=False)
            self._observe()
        return self.get_observations()

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        """Apply ``actions`` (num_envs, 29) and advance every world one policy step (resetting the done ones).

        Returns:
            (observations, rewards (num_envs,), dones (num_envs,), extras) in rsl-rl's ``VecEnv`` layout.
        """
        if actions.shape != self.actions.shape:
            raise ValueError(
                f"actions must have shape {tuple(self.actions.shape)}, got {tuple(actions.shape)}"
            )
        self.action_in.copy_(actions)
        with wp.ScopedDevice(self.wp_device):
            self._run_step_device()
            self.step_count += 1
            self.sampler.step()  # host cadence: update() every K steps, between graph replays
            extras = self._log()
        return self.get_observations(), self._reward.clone(), self.dones.clone(), extras

    def _run_step_device(self) -> None:
        """``_step_device`` eagerly (CPU, or capture off), or as one CUDA graph: the first call is
        the warm-up (a real, eager step: compiles kernels, lets mujoco-warp and torch settle), then
        the capture (records, runs nothing); later calls replay it."""
        if not self.use_graph:
            self._step_device()
        elif self._graph is not None:
            wp.capture_launch(self._graph)
        else:
            self._step_device()
            stream = self.wp_device.stream
            allocs = _torch_allocations(self.device)
            with torch.cuda.stream(wp.stream_to_torch(stream)):  # torch ops into the same capture
                with wp.ScopedCapture(device=self.wp_device, stream=stream) as capture:
                    self._step_device()
            if _torch_allocations(self.device) != allocs:
                # A torch op allocated inside the capture: its memory goes back to torch's cache
                # while the graph keeps writing it. The capture ran nothing, so the state is the
                # warm-up step's: drop the graph and stay eager.
                warnings.warn(
                    "TrackingEnv: torch allocated memory while capturing the env step; "
                    "running the step eagerly (EnvConfig.capture_graph ignored)",
                    RuntimeWarning,
                    stacklevel=3,
                )
                self.use_graph = False
                return
            self._graph = capture.graph

    def _step_device(self) -> None:
        """One env step on persistent device buffers only (the captured part of ``step``).

        Reads ``action_in``; leaves rewards/terms, ``dones``, terminations, the finished worlds'
        episode sums (``_done_term_sums``) and the next observations in their buffers. Contract for
        the capture: no host reads or syncs, no allocation (torch writes in place or ``out=``), no
        Python state change, the same launch arguments at every call (tests/env: test_step_device_*).
        """
        sim, d, t = self.sim, self.sim.data, self.terminations
        self.last_actions.copy_(self.actions)
        self.actions.copy_(self.action_in)
        # A non-finite action (a diverged policy) never reaches the sim: zeroed, its world reset below.
        torch.abs(self.actions, out=self._abs_actions)
        torch.lt(self._abs_actions, float("inf"), out=self._finite_elems)  # False for NaN and ±inf
        torch.all(self._finite_elems, dim=1, out=self._finite_actions)
        torch.logical_not(self._finite_actions, out=self._bad_actions)
        self.actions.masked_fill_(self._bad_actions.unsqueeze(1), 0.0)
        torch.mul(self.action_scale, self.actions, out=self._scaled_actions)
        # With an action delay the target waits in its buffer; the sim's before_substep applies it.
        target = sim.ctrl if self.action_delay is None else self._delayed_target
        torch.add(self.default_joint_pos, self._scaled_actions, out=target)
        self.randomizer.push(d.qpos, d.qvel, self.dt)
        if self._sim_graph_arg:
            sim.step(graph=not self.use_graph)  # inside the env's graph: no nested capture
        else:
            sim.step()
        if self.action_delay is not None:
            self.action_delay.end_step()
        # Data's kinematics are the last substep's start: bring every world to its post-step
        # qpos/qvel before anything reads them (rewards, terminations and observations: one state).
        self._refresh_kinematics()
        advance_counter(self.step_counter)
        self._episode_length += 1
        self.motion_time += self.dt
        self._measure()
        t.compute(self.termination_inputs, self.ref)
        torch.bitwise_or(self._nonfinite, self._bad_actions, out=self._nonfinite)
        self.rewards.compute(self.reward_inputs, self.ref)
        torch.abs(self._reward, out=self._abs_rewards)  # a non-finite reward (finite state) diverged too
        torch.lt(self._abs_rewards, float("inf"), out=self._bad_rewards)
        torch.logical_not(self._bad_rewards, out=self._bad_rewards)
        torch.bitwise_or(self._nonfinite, self._bad_rewards, out=self._nonfinite)
        torch.bitwise_or(self._terminated, self._nonfinite, out=self._terminated)  # reset this step
        # A diverged (non-finite) world is reset this step; its reward and terms carry no meaning and
        # would poison GAE and the logs: only the termination penalty is kept.
        self._reward.masked_fill_(self._nonfinite, self._nonfinite_reward)
        self._terms.masked_fill_(self._nonfinite.unsqueeze(1), 0.0)
        self._termination_term.masked_fill_(self._nonfinite, self._nonfinite_reward)
        self.term_sums += self._terms
        torch.bitwise_or(self._terminated, self._time_out, out=self.dones)
        torch.mul(self.term_sums, self.dones.unsqueeze(1), out=self._done_term_sums)  # for the log
        self.reset_mask.copy_(self.dones)
        self.failed.copy_(self._terminated)
        self._reset_masked(record=True)
        self._observe()

    # --------------------------------------------------------------------------- internals
    def _measure(self) -> None:
        """Robot-side quantities and the reference at the current motion time (kinematics refreshed)."""
        sim, d = self.sim, self.sim.data
        compute_body_velocities(d.xpos, d.subtree_com, d.cvel, self.body_lin_vel, self.body_ang_vel)
        compute_com(sim.model.body_mass, d.xipos, self.com)
        # Contacts are the last substep's: its collision (contact.pos, at that substep's start) and
        # its constraint forces (efc.force), which are what acted over it; no kinematics refresh
        # changes them. Mixed with the post-step state: the CoP of a world in contact is the mean of
        # those contact points (≤ one substep of foot motion old) next to the post-step CoM (balance
        # reward, critic com/cop); foot_slip is the post-step foot speed while those forces say
        # "in contact"; a world without foot force gets the post-step CoM's ground projection as CoP.
        self.contacts.compute(d, self.com, self.body_lin_vel)
        for out in self._contact_outputs:  # a diverged world's contacts are NaN until its reset
            torch.nan_to_num_(out, nan=0.0, posinf=0.0, neginf=0.0)
        lookup_reference(
            self.motions, self.wp_clip_id, self.wp_motion_time, self.origin, d.xpos, d.xquat, self.ref
        )

    def _reset_masked(self, record: bool, sample: bool = True) -> None:
        """Re-initialise the worlds of ``reset_mask`` (no host sync), then refresh their kinematics
        for the observations; ``sample=False`` keeps the (clip, time) in ``clip_id``/``motion_time``.

        The other worlds' kinematics are already the post-step ones (``_step_device`` refreshed every
        world before measuring) and the reset does not touch them."""
        self._reinit_worlds(record, sample)
        mask = self._reset_refresh_mask()
        self._refresh_kinematics(mask=mask)
        self._measure_kinematic(mask=mask)

    def _reset_refresh_mask(self, fast: bool | None = None) -> wp.array | None:
        """What the reset's refresh covers: the reset worlds on the fast path, None (every world) on the
        previous one. ``fast``: None follows ``EnvConfig.fast_reset``."""
        return self.wp_reset_mask if (self.cfg.fast_reset if fast is None else fast) else None

    def _refresh_kinematics(self, fast: bool | None = None, mask: wp.array | None = None) -> None:
        """Kinematics (no collision or solve) of the current qpos/qvel: every world, or ``mask``'s.

        After ``mjw.step`` Data holds the kinematics of the last substep's start, one substep behind
        qpos/qvel (up to 5 mm and 2 m/s in cvel with random actions): the step refreshes every world
        before measuring, the reset only the reset worlds (``mask``; the fused kernel's other worlds
        exit early and keep their rows bit-identical). Contact-derived quantities are not recomputed
        (``_measure``); those of reset worlds refresh at the next step. ``fast``: None follows
        ``EnvConfig.fast_reset`` (the benchmark times both paths on one env); the previous path
        (mujoco-warp's kinematics + com_pos + com_vel) has no mask and refreshes every world.
        """
        sim = self.sim
        if self.cfg.fast_reset if fast is None else fast:
            body_kinematics(sim.model, sim.data, mask)  # one launch: only the fields the task reads
        else:
            mjw.kinematics(sim.model, sim.data)
            mjw.com_pos(sim.model, sim.data)
            mjw.com_vel(sim.model, sim.data)

    def _reinit_worlds(self, record: bool, sample: bool, fast: bool | None = None) -> None:
        """The reset of the masked worlds itself: sampler, buffers, randomisation, reference state.

        ``fast``: None follows ``EnvConfig.fast_reset`` (the benchmark times both paths on one env)."""
        mask, sim, d = self.wp_reset_mask, self.sim, self.sim.data
        if record:
            self.sampler.record(mask, self.wp_failed, self.wp_clip_id, self.wp_motion_time)
        if sample:
            self.sampler.sample(mask, self.wp_clip_id, self.wp_motion_time)
        fast = self.cfg.fast_reset if fast is None else fast
        if fast:
            ins = [mask, self.wp_clip_durations, self.wp_clip_id]
            outs = [self.wp_world_duration, self.wp_episode_length, self.wp_term_sums]
            outs += [self.wp_actions, self.wp_last_actions]
            wp.launch(reset_buffers_kernel, self.num_envs, inputs=ins, outputs=outs, device=self.wp_device)
        else:
            torch.index_select(self.clip_durations, 0, self.clip_id, out=self.world_duration)
            # masked_fill, not a multiply by the keep mask: NaN·0 would stay NaN
            self._episode_length.masked_fill_(self.reset_mask, 0)
            for buf in (self.term_sums, self.actions, self.last_actions):
                buf.masked_fill_(self._reset_rows, 0.0)
        if self.cfg.randomize:
            self.randomizer.randomize_contacts(mask, sim.model.geom_friction, sim.model.geom_solref)
            self.randomizer.randomize_default_joint_pos(mask, self.wp_default_joint_pos)
            self.randomizer.arm_pushes(mask)
        # The reset state needs the new reference of the reset worlds only; it is looked up again
        # from their refreshed kinematics (_measure_kinematic), as the relative targets need.
        lookup_reference(
            self.motions, self.wp_clip_id, self.wp_motion_time, self.origin, d.xpos, d.xquat, self.ref,
            mask=mask if fast else None,
        )  # fmt: skip
        r = self.ref
        self.randomizer.reset_state(
            mask, r.body_pos_w, r.body_quat_w, r.body_lin_vel_w, r.body_ang_vel_w, r.joint_pos, r.joint_vel,
            d.qpos, d.qvel, noise=self.cfg.randomize,
        )  # fmt: skip
        if self.action_delay is not None:
            self.action_delay.reset(mask, d.qpos)

    def _make_action_delay(self) -> ActionDelay | None:
        """The per-world action delay of ``randomization.action_delay_ms`` (None when off, or with
        ``randomize`` false like every randomisation); refused where the backend cannot act between
        substeps."""
        cfg, sim = self.cfg, self.sim
        substeps = cfg.sim.substeps
        lo, hi = delay_substeps(cfg.randomization.action_delay_ms, sim.dt / substeps, substeps)
        if not (cfg.randomize and hi > 0):
            return None
        if not hasattr(sim, "before_substep"):
            raise ValueError(
                f"randomization.action_delay_ms {cfg.randomization.action_delay_ms}: backend {cfg.backend!r} "
                "cannot change the PD target between substeps; use the mujoco_warp backend"
            )
        delay = ActionDelay(sim.data.ctrl, lo, hi, cfg.randomization.seed)
        self._delayed_target = wp.to_torch(delay.target_new)
        sim.before_substep = delay.apply
        return delay

    def _measure_kinematic(self, mask: wp.array | None = None) -> None:
        """Body velocities, CoM and reference of the refreshed kinematics (after a reset).

        ``mask``: the reference of these worlds only (the others' was looked up by ``_measure`` on
        the same state and time); body velocities and CoM are cheap and rewritten for every world
        (unchanged inputs: the same values)."""
        d = self.sim.data
        compute_body_velocities(d.xpos, d.subtree_com, d.cvel, self.body_lin_vel, self.body_ang_vel)
        compute_com(self.sim.model.body_mass, d.xipos, self.com)
        lookup_reference(
            self.motions, self.wp_clip_id, self.wp_motion_time, self.origin, d.xpos, d.xquat, self.ref,
            mask=mask,
        )  # fmt: skip

    def _observe(self) -> None:
        self.observer.write_actor(self.wp_obs_actor, self.step_counter, noise=self.cfg.obs_noise)
        self.observer.write_critic(self.wp_obs_critic)

    def _log(self) -> dict:
        """Per-term step means, episode sums of finished worlds, and a smoothed success rate.

        Host part of the step (eager, after ``_step_device``): reads the step's persistent buffers.
        """
        dones, terminated, time_out, terms = self.dones, self._terminated, self._time_out, self._terms
        n_done = dones.sum()
        succ = (time_out & ~terminated).sum().to(torch.float32)
        self._succ.mul_(SUCCESS_DECAY).add_(succ)
        self._eps.mul_(SUCCESS_DECAY).add_(n_done.to(torch.float32))
        self.nan_resets += self._nonfinite.sum()
        log: dict[str, torch.Tensor] = {
            "Episode/success_rate": self._succ / self._eps.clamp(min=1e-6),
            "Episode/nan_resets": self.nan_resets.to(torch.float32),
            "Reward/w_track": self._w_track.mean(),
        }
        # Smoothed like the success rate: steps where no episode ended must not log zeros.
        self._ep_term_acc.mul_(SUCCESS_DECAY).add_(self._done_term_sums.sum(0))
        self._ep_count.mul_(SUCCESS_DECAY).add_(n_done.to(torch.float32))
        ep = self._ep_term_acc / self._ep_count.clamp(min=1e-6)
        step_mean = terms.mean(0)
        for i, name in enumerate(REWARD_TERMS):
            log[f"Reward/{name}"] = step_mean[i]
            log[f"Episode_Reward/{name}"] = ep[i]
        return {"time_outs": time_out, "log": log}

    def close(self) -> None:
        """No-op: the Warp buffers are freed with the env (rsl-rl's ``VecEnv`` interface)."""
        pass

    # ------------------------------------------------------------------------------ helpers
    def motion_names(self) -> list[str]:
        """Names of the loaded clips, in clip-id order."""
        return list(self.motions.names)

    def state_dict(self) -> dict:
        """What a resumed run carries over: the adaptive sampler's statistics and the step counters
        (the worlds themselves restart from fresh reference states)."""
        return {"sampler": self.sampler.state_dict(), "step_count": self.step_count,
                "step_counter": wp.to_torch(self.step_counter).cpu().clone()}  # fmt: skip

    def load_state_dict(self, state: dict) -> None:
        """Restore the sampler statistics and step counters saved by ``state_dict`` (exact resume)."""
        self.sampler.load_state_dict(state["sampler"])
        self.step_count = int(state["step_count"])
        wp.to_torch(self.step_counter).copy_(state["step_counter"])

    def __repr__(self) -> str:
        m = self.motions
        return (
            f"TrackingEnv({self.num_envs} worlds on {self.wp_device}, {m.num_clips} motions, "
            f"{np.sum(m.durations):.1f} s, obs {self.obs_actor.shape[1]}/{self.obs_critic.shape[1]})"
        )
