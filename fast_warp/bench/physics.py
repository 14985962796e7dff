"""Physics benchmarks (``python -m fast_warp.bench physics|contacts``).

``physics`` times raw mujoco-warp (``mjw.step`` × substeps in one CUDA graph, the baseline)
and ``BatchedSim.step`` side by side in the same process. ``contacts`` measures the peak
contact and constraint counts per world under random actions, to size the buffers.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import mujoco_warp as mjw
import torch
import warp as wp

from fast_warp import robot
from fast_warp.sim import BatchedSim, SimConfig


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


def bench_physics(worlds: list[int], steps: int, device: str | None) -> list[dict]:
    rows = []
    for n in worlds:
        sim = BatchedSim(SimConfig(num_worlds=n, device=device))
        raw = _time(_raw_mjw(sim), steps, sim.device)
        sim.reset_to_default()
        ours = _time(sim.step, steps, sim.device)
        rows.append(
            dict(
                worlds=n, raw_env_sps=n * steps / raw, sim_env_sps=n * steps / ours, substeps=sim.cfg.substeps
            )
        )
        del sim
    card = torch.cuda.get_device_name() if torch.cuda.is_available() else "cpu"
    print(f"\nphysics on {wp.get_device(device or None)} ({card})")
    head = f"{'worlds':>7} | {'raw mjw env-steps/s':>20} | {'BatchedSim env-steps/s':>23}"
    head += f" | {'physics-steps/s':>16}"
    print(head + " | ratio")
    for r in rows:
        print(
            f"{r['worlds']:>7} | {r['raw_env_sps']:>20,.0f} | {r['sim_env_sps']:>23,.0f} | "
            f"{r['sim_env_sps'] * r['substeps']:>16,.0f} | {r['sim_env_sps'] / r['raw_env_sps']:.3f}"
        )
    return rows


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
