"""Perturbed copies: how much a success rate hangs on marginal clips.

One evaluation of a long clip is chaotic, so a clip near the edge is tracked or lost by float rounding.
K copies of every clip, evaluated in one batch with the actor's observation noise at a small scale of the
training noise (every world draws its own stream), show it: the Succ of each copy, their mean ± std, and
per clip the share of copies tracked. Used by ``fast_warp.eval --repeats`` and
``fast_warp.adapt --eval_repeats``.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # kept light: fast_warp.eval's argument parsing reads REPEAT_NOISE
    from fast_warp.env.config import EnvConfig
    from fast_warp.motions.format import Motion

REPEAT_NOISE = 0.1  # default noise scale of the copies, x the training noise (ObsNoiseConfig)


def copies_of(motions: list[Motion], k: int) -> list[Motion]:
    """K copies of every clip, copy-major: ``name#r`` for copy r."""
    return [dataclasses.replace(m, name=f"{m.name}#{r}") for r in range(k) for m in motions]


def with_noise(cfg: EnvConfig, scale: float) -> EnvConfig:
    """An evaluation config (``eval_env_config``) with the actor's observation noise on, every width
    ``scale`` times the training one."""
    noise = {f.name: getattr(cfg.noise, f.name) * scale for f in dataclasses.fields(cfg.noise)}
    return dataclasses.replace(cfg, obs_noise=True, noise=dataclasses.replace(cfg.noise, **noise))


def copies_summary(per_motion: dict[str, np.ndarray], motions: list[Motion], k: int, scale: float,
                   succ_noise_free: float) -> dict:  # fmt: skip
    """The copies' outcome from an evaluation of ``copies_of(motions, k)`` (its per-motion arrays)."""
    ok = per_motion["success"].reshape(k, len(motions)).astype(bool)
    frames = per_motion["frames"].reshape(k, len(motions))
    mpjpe = per_motion["mpjpe"].reshape(k, len(motions))
    per_copy = 100.0 * ok.mean(axis=1)
    return {
        "repeats": k,
        "noise_scale": scale,
        "succ_noise_free": succ_noise_free,
        "succ_mean": float(per_copy.mean()),
        "succ_std": float(per_copy.std()),
        "succ_per_copy": per_copy.tolist(),
        "frames_per_copy": frames.sum(axis=1).astype(int).tolist(),
        "mpjpe_per_copy": [float(np.nanmean(row)) for row in mpjpe],
        "clip_success_rate": {m.name: float(col.mean()) for m, col in zip(motions, ok.T, strict=True)},
        "clips_that_vary": [m.name for m, col in zip(motions, ok.T, strict=True) if 0 < col.sum() < k],
    }


def summary_line(out: dict) -> str:
    """One line of ``copies_summary``'s outcome for the console."""
    per_copy = out["succ_per_copy"]
    return (f"{out['repeats']} copies at noise x{out['noise_scale']:g}: Succ {out['succ_mean']:.2f} ± "
            f"{out['succ_std']:.2f} % (range {min(per_copy):.2f}-{max(per_copy):.2f}; noise-free "
            f"{out['succ_noise_free']:.2f} %); {len(out['clips_that_vary'])} clip(s) tracked by some "
            "copies only")  # fmt: skip
