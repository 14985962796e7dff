"""Task-side benchmarks: our Warp task kernels vs their eager-PyTorch twin, and full env-step throughput.

    python -m fast_warp.bench task [--num_worlds 4096,8192] [--steps 100]
    python -m fast_warp.bench env  [--num_worlds 4096,8192] [--steps 200]

``task``: per env step, the task kernels TrackingEnv runs after the physics (body velocities, CoM,
contacts/CoP, reference lookup, terminations, rewards, observations, and the push + reset path on
``RESET_FRACTION`` of the worlds: sampler record/sample, randomisation, reference-state init,
re-measure) against ``fast_warp.bench.torch_twin.TorchTwin`` (the same computation in eager PyTorch), both
relative to ``BatchedSim.step`` timed on the same state in the same process. The kinematics refresh
of every world after the physics (identical for both) is timed apart both ways, and the reset path
plus its own refresh both ways (``EnvConfig.fast_reset``): the previous path (all-world reference
lookup, torch masked fills, ``mjw.kinematics``/``com_pos``/``com_vel`` of every world) and the fast
one (reset-world-only lookup and clears, the fused ``kernels.kinematics`` kernel masked to the reset
worlds). ``env``: ``TrackingEnv.step`` with random
actions beside ``BatchedSim.step`` alone,
with the whole env step captured as one CUDA graph (``EnvConfig.capture_graph=True``; off by
default: 1 % faster on an H100) and eager (``capture_graph=False``: physics graph only, task kernels
launched one by one) and with the previous reset path (``fast_reset=False``, graph as the first),
then a graph-vs-eager agreement check beside eager-vs-eager.
Both print Markdown tables for BENCHMARKS.md.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import numpy as np
import torch
import warp as wp

from fast_warp.bench.torch_twin import TorchTwin
from fast_warp.env import EnvConfig, TrackingEnv
from fast_warp.kernels.body_state import compute_body_velocities
from fast_warp.kernels.com import compute_com
from fast_warp.kernels.randomization import advance_counter
from fast_warp.kernels.reference import lookup_reference

GROUPS = ("body_vel", "com", "contacts", "reference", "terminations", "rewards", "observations", "reset")
RESET_FRACTION = 0.02  # worlds reset per step: ~1/50 (4–5 s clips, random starts, early falls)
WARMUP_ENV_STEPS = 10  # random-action env steps before timing (graph capture, contacts settle)


def _sync(device: wp.context.Device) -> None:
    wp.synchronize_device(device)
    if device.is_cuda:
        torch.cuda.synchronize()


def _time_ms(fn: Callable[[], object], steps: int, device: wp.context.Device, warmup: int = 3) -> float:
    """Mean wall time (ms) of ``fn`` over ``steps`` calls; only the final sync is inside the clock."""
    with wp.ScopedDevice(device):
        for _ in range(warmup):
            fn()
        _sync(device)
        t0 = time.perf_counter()
        for _ in range(steps):
            fn()
        _sync(device)
    return 1e3 * (time.perf_counter() - t0) / steps


def _make_env(
    n: int,
    device: str | None,
    seed: int = 0,
    capture: bool = True,
    fast_reset: bool = True,
    sim_graph: bool = True,
) -> TrackingEnv:
    """A warmed-up TrackingEnv; ``capture``: the whole-step graph, ``sim_graph``: the physics graph."""
    cfg = EnvConfig(num_worlds=n, device=device, seed=seed, capture_graph=capture, fast_reset=fast_reset)
    if not sim_graph:
        cfg = dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, use_graph=False))
    env = TrackingEnv(cfg)
    gen = torch.Generator(device=env.device).manual_seed(seed)
    for _ in range(WARMUP_ENV_STEPS):
        env.step(torch.randn(n, env.num_actions, device=env.device, generator=gen))
    return env


def _physics_ms(env: TrackingEnv, steps: int) -> float:
    """BatchedSim.step on the env's current state, which is restored afterwards (forward recomputes it)."""
    sim = env.sim
    saved = sim.qpos.clone(), sim.qvel.clone()
    ms = _time_ms(sim.step, steps, sim.device)
    sim.qpos.copy_(saved[0])
    sim.qvel.copy_(saved[1])
    sim.forward()
    return ms


def _reset_mask(n: int, device: torch.device, seed: int = 0) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    k = max(1, round(RESET_FRACTION * n))
    mask = torch.zeros(n, dtype=torch.bool)
    mask[torch.randperm(n, generator=gen)[:k]] = True
    return mask.to(device)


def kernel_groups(
    env: TrackingEnv, mask: torch.Tensor, fast: bool | None = None
) -> dict[str, Callable[[], None]]:
    """The task kernels of one TrackingEnv.step, by group (same launches and arguments as the env);
    ``fast``: the reset path (None: the env's ``EnvConfig.fast_reset``)."""
    sim, d, ref = env.sim, env.sim.data, env.ref
    failed = mask.clone()
    t, c, rw = env.terminations, env.contacts, env.rewards

    def terminations():
        t.compute(env.termination_inputs, ref)

    def rewards():
        rw.compute(env.reward_inputs, ref)

    def reset():
        # Pre-physics push, then TrackingEnv's reset of the masked worlds without the kinematics
        # refresh (timed apart), then the sampler's step (the env runs it after the step's graph).
        env.randomizer.push(d.qpos, d.qvel, env.dt)
        env.reset_mask.copy_(mask)
        env.failed.copy_(failed)
        env._reinit_worlds(record=True, sample=True, fast=fast)
        env._measure_kinematic(mask=env._reset_refresh_mask(fast))
        env.sampler.step()

    return {
        "body_vel": lambda: compute_body_velocities(
            d.xpos, d.subtree_com, d.cvel, env.body_lin_vel, env.body_ang_vel
        ),
        "com": lambda: compute_com(sim.model.body_mass, d.xipos, env.com),
        "contacts": lambda: c.compute(d, env.com, env.body_lin_vel),
        "reference": lambda: lookup_reference(
            env.motions, env.wp_clip_id, env.wp_motion_time, env.origin, d.xpos, d.xquat, ref
        ),
        "terminations": terminations,
        "rewards": rewards,
        "observations": env._observe,
        "reset": reset,
    }


def twin_groups(tw: TorchTwin, mask: torch.Tensor) -> dict[str, Callable[[], object]]:
    """The twin's computation by the same groups; later groups read inputs measured once up front."""
    env, failed = tw.env, mask.clone()
    m = tw.measure()
    ref, lin, ang, com = m["ref"], m["body_lin_vel"], m["body_ang_vel"], m["com"]
    term = tw.terminations(
        tw.qpos, tw.qvel, tw.xpos, tw.xquat, ref, tw.episode_length_buf, env.max_episode_length,
        tw.motion_time, tw.world_duration,
    )  # fmt: skip

    def rewards():
        return tw.rewards(
            tw.qpos, tw.xpos, tw.xquat, lin, ang, com, m["cop"], m["foot_contact"], m["undesired_count"],
            tw.actions, tw.last_actions, term["terminated"], ref,
        )  # fmt: skip

    def observations():
        actor = tw.actor_obs(
            tw.qpos, tw.qvel, tw.xpos, tw.xquat, lin, ang, tw.actions, tw.default_joint_pos, ref
        )
        critic = tw.critic_obs(actor, tw.xpos, tw.xquat, com, m["cop"], m["foot_contact"], ref)
        if env.cfg.obs_noise:
            actor = actor + (2.0 * torch.rand_like(actor) - 1.0) * tw.noise_scale
        return actor, critic

    def reset():
        tw.push(tw.qpos, tw.qvel)
        tw.reset(mask, failed)
        tw.sampler_steps += 1
        if tw.sampler_steps % max(1, tw.scfg.update_every) == 0:
            tw.sampler_update()

    return {
        "body_vel": lambda: tw.body_velocities(tw.xpos, tw.subtree_com, tw.cvel),
        "com": lambda: tw.com(tw.body_mass, tw.xipos),
        "contacts": lambda: tw.contacts(com, lin),
        "reference": lambda: tw.reference(tw.clip_id, tw.motion_time, tw.origin, tw.xpos, tw.xquat),
        "terminations": lambda: tw.terminations(
            tw.qpos,
            tw.qvel,
            tw.xpos,
            tw.xquat,
            ref,
            tw.episode_length_buf,
            env.max_episode_length,
            tw.motion_time,
            tw.world_duration,
        ),
        "rewards": rewards,
        "observations": observations,
        "reset": reset,
    }


def _kernel_step(env: TrackingEnv, groups: dict, actions: torch.Tensor) -> Callable[[], None]:
    """All task kernels of one step in env order, with the env's per-step bookkeeping."""

    def step():
        env.last_actions.copy_(env.actions)
        env.actions.copy_(actions)
        advance_counter(env.step_counter)
        env._episode_length += 1
        env.motion_time += env.dt
        for g in GROUPS:
            groups[g]()

    return step


def _table(head: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(head) + " |", "|" + "---:|" * len(head)]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows])


def _card(device: wp.context.Device) -> str:
    return torch.cuda.get_device_name(device.ordinal) if device.is_cuda else "cpu"


def _task_row(n: int, steps: int, device: str | None) -> dict:
    env = _make_env(n, device)
    dev, mask = env.wp_device, _reset_mask(n, env.device)
    actions = 0.3 * torch.randn(n, env.num_actions, device=env.device)
    row = dict(worlds=n, physics_ms=_physics_ms(env, steps))
    tw = TorchTwin(env)
    kg, tg = kernel_groups(env, mask), twin_groups(tw, mask)
    for g in GROUPS:
        row[f"{g}_kernels_ms"] = _time_ms(kg[g], steps, dev)
        row[f"{g}_twin_ms"] = _time_ms(tg[g], steps, dev)
        row[f"{g}_speedup"] = row[f"{g}_twin_ms"] / row[f"{g}_kernels_ms"]
    row["kernels_ms"] = _time_ms(_kernel_step(env, kg, actions), steps, dev)
    row["twin_ms"] = _time_ms(lambda: tw.step_task(actions, mask), steps, dev)

    row["rekinematics_ms"] = _time_ms(lambda: env._refresh_kinematics(fast=False), steps, dev)  # mjw
    row["kinematics_ms"] = _time_ms(lambda: env._refresh_kinematics(fast=True), steps, dev)  # fused
    env.reset_mask.copy_(mask)  # the reset's refresh: the fused kernel on the reset worlds only
    row["kinematics_reset_ms"] = _time_ms(
        lambda: env._refresh_kinematics(fast=True, mask=env.wp_reset_mask), steps, dev
    )
    row["reset_fast_ms"] = _time_ms(kernel_groups(env, mask, fast=True)["reset"], steps, dev)
    row["reset_old_ms"] = _time_ms(kernel_groups(env, mask, fast=False)["reset"], steps, dev)
    row["reset_path_old_ms"] = row["reset_old_ms"] + row["rekinematics_ms"]
    row["reset_path_fast_ms"] = row["reset_fast_ms"] + row["kinematics_reset_ms"]
    for k in ("kernels", "twin"):
        row[f"{k}_pct"] = 100.0 * row[f"{k}_ms"] / row["physics_ms"]
    row["speedup"] = row["twin_ms"] / row["kernels_ms"]
    return row


def bench_task(worlds: list[int], steps: int = 100, device: str | None = None) -> list[dict]:
    """Task kernels vs the PyTorch twin per env step, both relative to the physics step."""
    rows = [_task_row(n, steps, device) for n in worlds]
    dev = wp.get_device(device or None)
    print(
        f"\ntask kernels vs PyTorch twin on {dev} ({_card(dev)}), {steps} steps, reset {RESET_FRACTION:.0%}"
    )
    head = [
        "worlds",
        "physics ms/step",
        "kernels ms/step (% phys)",
        "torch twin ms/step (% phys)",
        "speed-up",
    ]
    head += [f"{g} ×" for g in GROUPS]
    body = [
        [f"{r['worlds']}", f"{r['physics_ms']:.3f}", f"{r['kernels_ms']:.3f} ({r['kernels_pct']:.1f} %)",
         f"{r['twin_ms']:.3f} ({r['twin_pct']:.1f} %)", f"{r['speedup']:.1f}×"]
        + [f"{r[f'{g}_speedup']:.1f}" for g in GROUPS]
        for r in rows
    ]  # fmt: skip
    print(_table(head, body))
    print("\nper group, ms/step (kernels / twin); the kinematics refresh after the physics apart")
    head = ["worlds"] + list(GROUPS) + ["mjw re-kinematics", "fused kinematics"]
    body = [
        [f"{r['worlds']}"]
        + [f"{r[f'{g}_kernels_ms']:.3f} / {r[f'{g}_twin_ms']:.3f}" for g in GROUPS]
        + [f"{r['rekinematics_ms']:.3f}", f"{r['kinematics_ms']:.3f}"]
        for r in rows
    ]
    print(_table(head, body))
    print("\nreset path + kinematics refresh, ms/step: previous (fast_reset=False) vs fast_reset")
    head = ["worlds", "reset (previous)", "mjw re-kinematics", "previous total", "reset (fast)"]
    head += ["fused kinematics (reset worlds)", "fast total", "saving"]
    body = [
        [f"{r['worlds']}", f"{r['reset_old_ms']:.3f}", f"{r['rekinematics_ms']:.3f}",
         f"{r['reset_path_old_ms']:.3f}", f"{r['reset_fast_ms']:.3f}", f"{r['kinematics_reset_ms']:.3f}",
         f"{r['reset_path_fast_ms']:.3f}", f"{r['reset_path_old_ms'] - r['reset_path_fast_ms']:.3f}"]
        for r in rows
    ]  # fmt: skip
    print(_table(head, body))
    return rows


def _env_ms(env: TrackingEnv, steps: int) -> float:
    pool = [torch.randn(env.num_envs, env.num_actions, device=env.device) for _ in range(8)]
    count = iter(range(1 << 62))
    return _time_ms(lambda: env.step(pool[next(count) % len(pool)]), steps, env.wp_device)


def _env_row(n: int, steps: int, device: str | None) -> dict:
    env = _make_env(n, device)
    env_ms = _env_ms(env, steps)
    phys_ms = _time_ms(env.sim.step, steps, env.wp_device)
    graph = env.use_graph
    del env
    eager_ms = _env_ms(_make_env(n, device, capture=False), steps)
    old_ms = _env_ms(_make_env(n, device, fast_reset=False), steps)  # the previous reset path
    return dict(
        worlds=n, env_ms=env_ms, eager_env_ms=eager_ms, physics_ms=phys_ms, env_sps=1e3 * n / env_ms,
        eager_env_sps=1e3 * n / eager_ms, physics_sps=1e3 * n / phys_ms,
        overhead_pct=100.0 * (env_ms - phys_ms) / phys_ms,
        eager_overhead_pct=100.0 * (eager_ms - phys_ms) / phys_ms, graph=graph,
        old_reset_env_ms=old_ms, env_over_physics=phys_ms / env_ms,
        old_reset_env_over_physics=phys_ms / old_ms,
    )  # fmt: skip


def _trajectory(env: TrackingEnv, steps: int, seed: int) -> list[tuple[torch.Tensor, ...]]:
    """(actor obs, critic obs, reward, dones) of ``steps`` env steps under seeded small random actions."""
    gen = torch.Generator(device=env.device).manual_seed(seed)
    out = []
    for _ in range(steps):
        obs, rew, dones, _ = env.step(0.3 * torch.randn(env.num_envs, env.num_actions, device=env.device,
                                                        generator=gen))  # fmt: skip
        out.append((obs["policy"], obs["critic"], rew, dones))
    return out


def graph_agreement(n: int, steps: int, device: str | None) -> dict:
    """Does the whole-step graph compute what the eager step computes? Max |difference| of observations
    and rewards, and the share of worlds whose done flag differs, graph vs eager, beside eager vs eager
    (the physics' own run-to-run spread: mujoco-warp's contact and solver reductions use atomics).
    ``graph`` says whether the first env really replayed a graph (False: the check compared eager runs)."""
    envs = [_make_env(n, device, capture=c) for c in (True, False, False)]
    graph = envs[0].use_graph
    runs = [_trajectory(env, steps, seed=1) for env in envs]

    def diff(a: list, b: list) -> dict:
        # torch's max and np.max propagate NaN (Python's max would drop it)
        pairs = list(zip(a, b, strict=True))
        worst = [float(np.max([(x[i] - y[i]).abs().max().item() for x, y in pairs])) for i in (0, 1, 2)]
        done = max((x[3] != y[3]).float().mean().item() for x, y in pairs)
        first = float(np.max([(a[0][i] - b[0][i]).abs().max().item() for i in (0, 1, 2)]))
        return dict(first_step=first, actor=worst[0], critic=worst[1], reward=worst[2], dones=done)

    pairs = {"graph_vs_eager": diff(runs[0], runs[1]), "eager_vs_eager": diff(runs[1], runs[2])}
    return dict(worlds=n, steps=steps, graph=graph, **pairs)


def bench_env(worlds: list[int], steps: int = 200, device: str | None = None) -> list[dict]:
    """TrackingEnv.step throughput with random actions beside BatchedSim.step alone (same process),
    whole-step CUDA graph (EnvConfig.capture_graph) and eager."""
    rows = [_env_row(n, steps, device) for n in worlds]
    dev = wp.get_device(device or None)
    mode = "one CUDA graph per env step" if rows[0]["graph"] else "eager (no env graph on this device)"
    print(
        f"\nTrackingEnv.step vs BatchedSim.step on {dev} ({_card(dev)}), {steps} steps, random actions; "
        f"TrackingEnv: {mode}, eager: capture_graph=False; env/physics: env-steps/s over BatchedSim's; "
        "previous reset: fast_reset=False (otherwise as TrackingEnv)"
    )
    head = ["worlds", "TrackingEnv env-steps/s", "BatchedSim env-steps/s", "env ms/step", "physics ms/step"]
    head += ["tracking overhead", "eager env ms/step", "eager overhead", "graph speed-up", "env/physics"]
    head += ["previous reset env ms/step", "previous reset env/physics"]
    body = [
        [f"{r['worlds']}", f"{r['env_sps']:,.0f}", f"{r['physics_sps']:,.0f}", f"{r['env_ms']:.3f}",
         f"{r['physics_ms']:.3f}", f"{r['overhead_pct']:.1f} %", f"{r['eager_env_ms']:.3f}",
         f"{r['eager_overhead_pct']:.1f} %", f"{r['eager_env_ms'] / r['env_ms']:.2f}×",
         f"{r['env_over_physics']:.3f}", f"{r['old_reset_env_ms']:.3f}",
         f"{r['old_reset_env_over_physics']:.3f}"]
        for r in rows
    ]  # fmt: skip
    print(_table(head, body))
    if rows[0]["graph"]:
        check = graph_agreement(worlds[0], 50, device)
        if not check["graph"]:
            print("\nWhole-step graph vs eager: the graph fell back to eager; no agreement check")
            return rows
        print(
            f"\nWhole-step graph vs eager, {check['worlds']} worlds, {check['steps']} steps, same seed "
            "(max |difference| over all steps; dones: largest share of worlds that differ in one step)"
        )
        cols = ("first_step", "actor", "critic", "reward", "dones")
        pairs = (("graph vs eager", "graph_vs_eager"), ("eager vs eager", "eager_vs_eager"))
        body = [[name, *(f"{check[key][k]:.3g}" for k in cols)] for name, key in pairs]
        print(_table(["pair", "first step", "actor obs", "critic obs", "reward", "dones"], body))
    return rows
