"""Per-kernel GPU time of one ``TrackingEnv.step``: which kernels the step spends its time in.

    python -m fast_warp.bench profile [--num_worlds 4096] [--steps 20] [--top 25]

Warp's CUDA activity timing (``wp.timing_begin``/``wp.timing_end``) records every kernel, memcpy and
memset of ``steps`` eager env steps (random actions, automatic resets). The table sums each kernel's
GPU time per env step and names the Python module that defines it (``fast_warp.kernels.*``: our task
kernels; ``mujoco_warp.*``: the physics), so a reset kernel that still walks every world stands out
beside the physics. GPU kernel time, not wall time: the activity timing itself stretches the kernels
(on an H200 the summed time of a 4096-world step came out 1.7x the captured step's wall time), so read
the shares. The step runs eagerly, physics included (a captured graph is timed as one activity).
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import torch
import warp as wp

KERNEL_PREFIXES = ("forward kernel ", "backward kernel ", "builtin kernel ")
HASH_SUFFIX = re.compile(r"_[0-9a-f]{8}$")  # Warp's mangled name: "<key>_<8 hex digits of the hash>"
PHYSICS_OWNER = "mujoco_warp"


@dataclass
class KernelRow:
    """One kernel (or memcpy/memset) summed over the profiled steps."""

    name: str
    owner: str
    calls_per_step: float
    ms_per_step: float
    share: float  # of all recorded GPU time


def kernel_key(activity: str) -> str:
    """The kernel's Python name from a Warp timing name ("forward kernel com_kernel_1a2b3c4d")."""
    for prefix in KERNEL_PREFIXES:
        if activity.startswith(prefix):
            return HASH_SUFFIX.sub("", activity.removeprefix(prefix))
    return activity


def kernel_owners() -> dict[str, str]:
    """{kernel key: Python module that defines it} over every Warp module loaded so far (keys defined in
    several modules list them all, joined by '|'). The Python module, not the Warp module: a kernel
    built inside a function (mujoco_warp's solver makes many) gets a Warp module of its own, named
    after the kernel and its hash."""
    from warp._src.context import user_modules  # no public listing of loaded modules

    owners: dict[str, set[str]] = {}
    for name, module in list(user_modules.items()):
        for key, kernel in getattr(module, "kernels", {}).items():
            owner = getattr(getattr(kernel, "func", None), "__module__", None) or name
            owners.setdefault(key, set()).add(owner)
    return {key: "|".join(sorted(names)) for key, names in owners.items()}


def owner_group(owner: str) -> str:
    """Coarse owner for the summary: the physics, our task kernels, or the module itself."""
    if owner.startswith(PHYSICS_OWNER):
        return "physics (mujoco_warp)"
    if owner.startswith(("fast_warp.", "kernels.")):
        return "task kernels (fast_warp)"
    return owner


def aggregate(results: Iterable, steps: int, owners: dict[str, str]) -> list[KernelRow]:
    """Sum ``wp.TimingResult``-like records (``.name``, ``.elapsed`` ms) per kernel; rows by time."""
    if steps < 1:
        raise ValueError(f"steps {steps}: must be >= 1")
    totals: dict[str, list[float]] = {}
    for r in results:
        total = totals.setdefault(kernel_key(r.name), [0, 0.0])
        total[0] += 1
        total[1] += r.elapsed
    grand = sum(ms for _, ms in totals.values()) or 1.0
    rows = [
        KernelRow(key, owners.get(key, "memcpy/memset" if key.startswith("mem") else "?"),
                  count / steps, ms / steps, ms / grand)
        for key, (count, ms) in totals.items()
    ]  # fmt: skip
    return sorted(rows, key=lambda row: -row.ms_per_step)


def group_totals(rows: list[KernelRow]) -> dict[str, tuple[float, float]]:
    """{owner group: (ms per step, share)}, largest first."""
    out: dict[str, list[float]] = {}
    for row in rows:
        acc = out.setdefault(owner_group(row.owner), [0.0, 0.0])
        acc[0] += row.ms_per_step
        acc[1] += row.share
    return dict(sorted(((k, (v[0], v[1])) for k, v in out.items()), key=lambda kv: -kv[1][0]))


def profile_env(
    n: int, steps: int, device: str | None, timer: tuple[Callable, Callable] | None = None
) -> tuple[list[KernelRow], float]:
    """Kernel rows of ``steps`` eager env steps at ``n`` worlds, and their wall ms per step. ``timer``:
    (begin, end) in place of Warp's CUDA activity timing (tests run the path on the CPU with it)."""
    from fast_warp.bench.task import _env_ms, _make_env, _sync

    dev = wp.get_device(device or None)
    if timer is None and not dev.is_cuda:
        raise SystemExit(f"bench profile: {dev} has no CUDA activity timing; run it on a GPU")
    # no physics graph either: a captured graph is timed as one activity, not per kernel
    env = _make_env(n, device, capture=False, sim_graph=False)
    wall_ms = _env_ms(env, steps)  # not under the profiler: its events add latency
    gen = torch.Generator(device=env.device).manual_seed(1)
    pool = [torch.randn(n, env.num_actions, device=env.device, generator=gen) for _ in range(8)]
    _sync(env.wp_device)
    begin, end = timer or (wp.timing_begin, wp.timing_end)
    begin(cuda_filter=wp.TIMING_KERNEL | wp.TIMING_KERNEL_BUILTIN | wp.TIMING_MEMCPY | wp.TIMING_MEMSET)
    for i in range(steps):
        env.step(pool[i % len(pool)])
    results = end()
    return aggregate(results, steps, kernel_owners()), wall_ms


def bench_profile(worlds: list[int], steps: int = 20, device: str | None = None, top: int = 25) -> dict:
    """Print the per-kernel table and the owner summary at each world count; return the rows."""
    from fast_warp.bench.task import _card, _table

    out, dev = {}, wp.get_device(device or None)
    for n in worlds:
        rows, wall_ms = profile_env(n, steps, device)
        gpu_ms = sum(r.ms_per_step for r in rows)
        print(
            f"\nTrackingEnv.step GPU time per kernel on {dev} ({_card(dev)}), {n} worlds, {steps} eager "
            f"steps, random actions: {gpu_ms:.3f} ms of GPU work per step (as timed, summed), "
            f"{wall_ms:.3f} ms wall per step unprofiled (eager, physics graph off: the solver's "
            "host-checked loop)"
        )
        body = [[k, f"{ms:.3f}", f"{100 * share:.1f} %"] for k, (ms, share) in group_totals(rows).items()]
        print(_table(["owner", "GPU ms/step", "share"], body))
        body = [
            [r.name, r.owner, f"{r.calls_per_step:.1f}", f"{r.ms_per_step:.4f}", f"{100 * r.share:.1f} %"]
            for r in rows[:top]
        ]
        print(_table(["kernel", "module", "launches/step", "GPU ms/step", "share"], body))
        out[n] = rows
    return out
