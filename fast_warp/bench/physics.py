"""Physics benchmarks (``python -m fast_warp.bench physics|contacts``).

``physics`` times raw mujoco-warp (``mjw.step`` × substeps in one CUDA graph) and ``BatchedSim.step``
side by side in the same process, for the faithful scene (the baseline row) and each physics setting
asked for (collision mode, solver iterations, substeps at the same 0.02 s policy step).
``contacts`` measures the peak contact and constraint counts per world under random actions, to size
the buffers.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace

import mujoco_warp as mjw
import torch
import warp as wp

from fast_warp import robot
from fast_warp.sim import BatchedSim, SimConfig
from fast_warp.sim.contact_pairs import candidate_pairs
from fast_warp.sim.scene import SceneConfig

POLICY_DT = SceneConfig.timestep * SimConfig.substeps  # s: the policy step every variant keeps (0.02)


def _time(fn: Callable[[], None], steps: int, device) -> float:
    fn()
    wp.synchronize_device(device)
    t0 = time.perf_counter()
    for _ in range(steps):
        fn()
    wp.synchronize_device(device)
    return time.perf_counter() - t0


def _raw_mjw(sim: BatchedSim) -> Callable[[], None]:
    """Plain mujoco-warp: substeps of mjw.step captured in a graph (what mujoco-warp users run)."""
    m, d, n = sim.model, sim.data, sim.cfg.substeps
    if not sim.device.is_cuda:
        return lambda: [mjw.step(m, d) for _ in range(n)] and None
    with wp.ScopedDevice(sim.device):
        for _ in range(n):
            mjw.step(m, d)
        with wp.ScopedCapture() as cap:
            for _ in range(n):
                mjw.step(m, d)
    graph = cap.graph
    return lambda: wp.capture_launch(graph)


@dataclass(frozen=True)
class Physics:
    """One physics setting of the speed table; the defaults are the faithful scene (the baseline)."""

    collisions: str = SceneConfig.collisions
    iterations: int = SceneConfig.iterations
    ls_iterations: int = SceneConfig.ls_iterations
    substeps: int = SimConfig.substeps

    def sim_config(self, worlds: int, device: str | None) -> SimConfig:
        # substeps at a fixed policy step (0.02 s): fewer substeps mean a longer physics step, never a
        # different control rate (a policy trained at 50 Hz is evaluated at 50 Hz)
        scene = SceneConfig(
            collisions=self.collisions,
            iterations=self.iterations,
            ls_iterations=self.ls_iterations,
            timestep=POLICY_DT / self.substeps,
        )
        return SimConfig(num_worlds=worlds, device=device, substeps=self.substeps, scene=scene)

    def label(self) -> str:
        return f"{self.collisions} it{self.iterations}/{self.ls_iterations} sub{self.substeps}"


def physics_variants(
    collisions: Sequence[str] = ("full",),
    iterations: Sequence[int] = (10,),
    ls_iterations: Sequence[int] = (20,),
    substeps: Sequence[int] = (4,),
    grid: bool = False,
) -> list[Physics]:
    """The baseline first, then each given value changed alone (``grid``: every combination)."""
    base = Physics()
    if grid:
        combos = itertools.product(collisions, iterations, ls_iterations, substeps)
        out = [Physics(*c) for c in combos]
    else:
        out = [replace(base, collisions=c) for c in collisions]
        out += [replace(base, iterations=i) for i in iterations]
        out += [replace(base, ls_iterations=i) for i in ls_iterations]
        out += [replace(base, substeps=n) for n in substeps]
    return [base] + [v for v in dict.fromkeys(out) if v != base]


def bench_physics(
    worlds: list[int],
    steps: int,
    device: str | None,
    variants: Sequence[Physics] = (Physics(),),
    pose: str = "default",
) -> list[dict]:
    """env-steps/s of raw mujoco-warp and ``BatchedSim.step`` for each physics setting, in one process;
    ``ratio`` is BatchedSim's throughput over the baseline's (the first variant) at the same world count.
    ``pose="random"``: fixed random PD targets per world (seeded), so robots fall and limbs collide."""
    rows = []
    for n in worlds:
        for v in variants:
            sim = BatchedSim(v.sim_config(n, device))
            _set_pose(sim, pose)
            raw = _time(_raw_mjw(sim), steps, sim.device)
            sim.reset_to_default()
            _set_pose(sim, pose)
            ours = _time(sim.step, steps, sim.device)
            contacts = int(sim.nacon[0]) / n
            pairs = candidate_pairs(sim.mjm)
            rows.append(
                dict(
                    worlds=n, physics=v.label(), **asdict(v), raw_env_sps=n * steps / raw,
                    sim_env_sps=n * steps / ours, self_pairs=pairs["self"], contacts_per_world=contacts,
                )
            )  # fmt: skip
            del sim
    for r in rows:
        base = next(b for b in rows if b["worlds"] == r["worlds"])
        r["ratio"] = r["sim_env_sps"] / base["sim_env_sps"]
    card = torch.cuda.get_device_name() if torch.cuda.is_available() else "cpu"
    print(f"\nphysics on {wp.get_device(device or None)} ({card}), {steps} policy steps of {POLICY_DT} s, "
          f"pose {pose}; ratio: BatchedSim vs the first row of the same world count")  # fmt: skip
    head = f"{'worlds':>7} | {'physics':<24} | {'self pairs':>10} | {'raw mjw env-steps/s':>20} | "
    head += f"{'BatchedSim env-steps/s':>23} | {'physics-steps/s':>16} | {'contacts/world':>14} | ratio"
    print(head)
    for r in rows:
        print(
            f"{r['worlds']:>7} | {r['physics']:<24} | {r['self_pairs']:>10} | {r['raw_env_sps']:>20,.0f} | "
            f"{r['sim_env_sps']:>23,.0f} | {r['sim_env_sps'] * r['substeps']:>16,.0f} | "
            f"{r['contacts_per_world']:>14.1f} | {r['ratio']:.3f}"
        )
    return rows


def _set_pose(sim: BatchedSim, pose: str) -> None:
    if pose == "default":
        return
    gen = torch.Generator(device=sim.ctrl.device).manual_seed(0)
    scale = torch.as_tensor(robot.ACTION_SCALE, device=sim.ctrl.device, dtype=sim.ctrl.dtype)
    noise = torch.randn(sim.ctrl.shape, generator=gen, device=sim.ctrl.device, dtype=sim.ctrl.dtype)
    sim.ctrl[:] = torch.as_tensor(robot.DEFAULT_JOINT_POS, device=sim.ctrl.device) + 2 * scale * noise


def bench_contacts(worlds: int, steps: int, device: str | None) -> dict:
    """Peak contacts/constraints per world under random PD targets (falls included)."""
    sim = BatchedSim(SimConfig(num_worlds=worlds, device=device, nconmax=96, njmax=512))
    scale = torch.as_tensor(robot.ACTION_SCALE, device=sim.ctrl.device, dtype=sim.ctrl.dtype)
    q0 = torch.as_tensor(robot.DEFAULT_JOINT_POS, device=sim.ctrl.device, dtype=sim.ctrl.dtype)
    nefc = wp.to_torch(sim.data.nefc)
    peak_con, peak_efc = 0, 0
    for i in range(steps):
        sim.ctrl[:] = q0 + scale * torch.randn_like(sim.ctrl)
        sim.step()
        if i % 10 == 0:
            peak_con = max(peak_con, int(sim.nacon[0]) / worlds)
            peak_efc = max(peak_efc, int(nefc.max()))
        if i % 100 == 99:
            sim.reset_to_default()
    out = dict(worlds=worlds, mean_contacts_per_world_peak=peak_con, max_constraints_per_world=peak_efc)
    print(out)
    return out
