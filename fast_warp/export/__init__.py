"""Rollout record and exporters: OpenUSD stages (usd-core) and videos (mujoco.Renderer).

Importing this package picks an offscreen GL backend for mujoco if MUJOCO_GL is unset and mujoco
is not imported yet: egl where an NVIDIA driver is present, else osmesa. The exporters are
imported lazily (``from fast_warp.export.usd import export_usd`` etc. also works).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path


def default_gl_backend() -> str:
    return "egl" if Path("/proc/driver/nvidia/version").exists() else "osmesa"


if "MUJOCO_GL" not in os.environ and "mujoco" not in sys.modules:
    os.environ["MUJOCO_GL"] = default_gl_backend()

from fast_warp.export.rollout import Rollout, RolloutError, load_rollout_or_motion  # noqa: E402


def export_usd(*args, **kwargs):
    from fast_warp.export.usd import export_usd as f

    return f(*args, **kwargs)


def render_video(*args, **kwargs):
    from fast_warp.export.video import render_video as f

    return f(*args, **kwargs)


export_usd.__doc__ = "See fast_warp.export.usd.export_usd."
render_video.__doc__ = "See fast_warp.export.video.render_video."

__all__ = [
    "Rollout",
    "RolloutError",
    "default_gl_backend",
    "export_usd",
    "load_rollout_or_motion",
    "render_video",
]
