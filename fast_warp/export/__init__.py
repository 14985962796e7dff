"""Rollout record and exporters: OpenUSD stages (usd-core) and videos (mujoco.Renderer).

The offscreen GL backend for mujoco is picked by ``import fast_warp`` (see ``fast_warp/__init__.py``).
The exporters are imported lazily (``from fast_warp.export.usd import export_usd`` etc. also works).
"""

from __future__ import annotations

from fast_warp.export.formats import USD_SUFFIXES, VIDEO_SUFFIXES  # re-exported (their home: formats)
from fast_warp.export.rollout import Rollout, RolloutError, load_rollout_or_motion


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
    "USD_SUFFIXES",
    "VIDEO_SUFFIXES",
    "export_usd",
    "load_rollout_or_motion",
    "render_video",
]
