"""Latency benchmark on loopback: a ``serve`` subprocess streams frames, an in-process tracker acts on them.

publish → action = tracker's action time − the frame's publisher timestamp (both CLOCK_MONOTONIC
on this host); receive → action starts when the tracker pulls the frame off its socket. ONNX
inference is timed inside the loop and, separately, in isolation on random observations.
"""

from __future__ import annotations

import os
import platform
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnx

from fast_warp.teleop.policy import OnnxPolicy, export_fresh_policy
from fast_warp.teleop.tracker import Tracker, TrackerConfig


@dataclass
class BenchConfig:
    frames: int = 3000
    rate: float = 50.0
    endpoint: str = "tcp://127.0.0.1:5557"
    policy: str | None = None  # ONNX file; None: a freshly initialised actor of the paper's size
    motion: str = "walk_in_place"
    inference_runs: int = 2000
    startup_timeout_s: float = 60.0  # publisher start (imports) on a busy host


def _pct(x) -> tuple[float, float, int]:
    a = np.asarray(x, dtype=np.float64)
    return float(np.percentile(a, 50)), float(np.percentile(a, 99)), int(a.size)


def time_inference(policy: OnnxPolicy, runs: int, seed: int = 0) -> list[float]:
    """ms per ``act`` on random observations, after a short warm-up."""
    obs = np.random.default_rng(seed).normal(size=(runs + 50, policy.obs_dim)).astype(np.float32)
    out = []
    for i, x in enumerate(obs):
        t = time.perf_counter_ns()
        policy.act(x)
        if i >= 50:
            out.append((time.perf_counter_ns() - t) / 1e6)
    return out


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def run_bench(cfg: BenchConfig, out=sys.stderr) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        path = cfg.policy or str(export_fresh_policy(Path(tmp) / "fresh.onnx", small=False)[1])
        policy = OnnxPolicy(path)
        cmd = [sys.executable, "-m", "fast_warp.teleop", "serve", "--endpoint", cfg.endpoint,
               "--rate", str(cfg.rate), "--frames", str(cfg.frames), "--loop", "--motion", cfg.motion,
               "--wait-subscriber", str(cfg.startup_timeout_s), "--quiet"]  # fmt: skip
        tracker_cfg = TrackerConfig(endpoint=cfg.endpoint, rate=cfg.rate, status_interval_s=10.0)
        stop = threading.Event()
        with Tracker(policy, tracker_cfg, out=out) as tracker:
            proc = subprocess.Popen(cmd, env=dict(os.environ, PYTHONUNBUFFERED="1"))

            def watch() -> None:
                proc.wait()
                time.sleep(0.5)  # let the last frames arrive
                stop.set()

            watcher = threading.Thread(target=watch, daemon=True)
            watcher.start()
            try:
                stats = tracker.run(stop)
            finally:
                if proc.poll() is None:
                    proc.terminate()
                proc.wait(timeout=10)
                watcher.join(timeout=5)
        isolated = time_inference(policy, cfg.inference_runs)
        params = int(sum(np.prod(t.dims) for t in onnx.load(path).graph.initializer))
    return {
        "cpu": cpu_name(),
        "cores": os.cpu_count(),
        "policy": Path(cfg.policy).name if cfg.policy else "fresh FAST actor (MoE 12 × 512-256-128)",
        "policy_params": params,
        "rate": cfg.rate,
        "frames_sent": cfg.frames,
        "frames_used": len(stats.pub_to_action_ms),
        "gaps": stats.gaps,
        "overruns": stats.overruns,
        "publish_to_action_ms": _pct(stats.pub_to_action_ms),
        "receive_to_action_ms": _pct(stats.rx_to_action_ms),
        "tick_compute_ms": _pct(stats.compute_ms),
        "inference_loop_ms": _pct(stats.inference_ms),
        "inference_isolated_ms": _pct(isolated),
    }


def markdown(r: dict) -> str:
    rows = [
        ("publish → policy action (loopback ZeroMQ)", "publish_to_action_ms"),
        ("receive → policy action", "receive_to_action_ms"),
        ("control tick: reference + observation + ONNX", "tick_compute_ms"),
        ("ONNX inference per step, in the loop", "inference_loop_ms"),
        ("ONNX inference per step, isolated", "inference_isolated_ms"),
    ]
    lines = [
        f"Teleop latency: {r['cpu']} ({r['cores']} cores, shared), onnxruntime CPU, 1 thread; policy "
        f"{r['policy']}, {r['policy_params']:,} parameters; {r['frames_used']}/{r['frames_sent']} frames "
        f"at {r['rate']:g} Hz, {r['gaps']} lost, {r['overruns']} overruns.",
        "",
        "| quantity | p50 (ms) | p99 (ms) | samples |",
        "|---|---|---|---|",
    ]
    lines += [f"| {name} | {r[k][0]:.3f} | {r[k][1]:.3f} | {r[k][2]} |" for name, k in rows]
    return "\n".join(lines)
