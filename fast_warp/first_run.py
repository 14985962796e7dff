"""What a first run prints before going quiet: Warp's start-up without the no-GPU noise, and a line
saying that MuJoCo-Warp's kernels are compiling when Warp's kernel cache does not hold them yet."""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

# The one line Warp's native library prints on every machine without an NVIDIA driver. It says
# nothing a CPU user can act on; every other line Warp prints at start-up is passed through.
NO_DRIVER_WARNING = "Could not find or load the NVIDIA CUDA driver"
# A module every MuJoCo-Warp step compiles; its cached object tells a warm cache from a cold one.
PROBE_MODULE = "wp_mujoco_warp._src.solver_"


def _linux_without_driver() -> bool:
    return sys.platform == "linux" and not Path("/proc/driver/nvidia/version").exists()


def init_warp() -> None:
    """``wp.init()`` (idempotent) at Warp's warning level; on a Linux machine without an NVIDIA driver,
    drop the CUDA-driver warning (the native library writes it to fd 2, below Python's sys.stderr)."""
    import warp as wp

    if not os.environ.get("FAST_WARP_WARP_VERBOSE"):
        wp.config.log_level = wp.LOG_WARNING  # one line per compiled module otherwise (hundreds)
    quiet = _linux_without_driver() and not os.environ.get("FAST_WARP_WARP_VERBOSE")
    if not quiet or wp._src.context.runtime is not None:
        wp.init()
        return
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            wp.init()
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            kept = [
                ln for ln in tmp.read().decode(errors="replace").splitlines() if NO_DRIVER_WARNING not in ln
            ]
    if kept:
        print("\n".join(kept), file=sys.stderr)


def kernel_cache_is_cold(device: str) -> bool:
    """True when Warp's kernel cache holds no compiled MuJoCo-Warp solver for this kind of device
    (a heuristic: a new MuJoCo-Warp version can still compile with a warm-looking cache)."""
    import warp as wp

    cache = wp.config.kernel_cache_dir
    if not cache or not os.path.isdir(cache):
        return True
    suffixes = (".o",) if device.startswith("cpu") else (".cubin", ".ptx")
    for entry in os.scandir(cache):
        if entry.name.startswith(PROBE_MODULE) and entry.is_dir():
            if any(f.endswith(suffixes) for f in os.listdir(entry.path)):
                return False
    return True


def announce_compile(device: str | None) -> None:
    """Start Warp; if the kernels for ``device`` (None: CUDA when available) are not cached yet, say so."""
    import warp as wp

    init_warp()
    device = device or ("cuda:0" if wp.is_cuda_available() else "cpu")
    if kernel_cache_is_cold(device):
        where, took = (
            ("the CPU", "1-3 min on 2 cores") if device.startswith("cpu") else ("the GPU", "a minute or two")
        )
        print(
            f"compiling MuJoCo-Warp and task kernels for {where} (first run only, {took}; "
            f"cached in {wp.config.kernel_cache_dir})",
            flush=True,
        )
