"""Physical plausibility of a decoded frame: what ``schema.decode``'s wire checks cannot see.

A frame is rejected (counted under ``REJECT_KINDS``) when a joint is beyond the G1's range by more than
``joint_margin``, the root is outside the plausible workspace, or the root moved faster than
``max_root_speed`` since the previous accepted frame of the stream. Joints within the margin are clamped
onto the range (retargeting noise). The tracker then holds the last good reference, as for a lost frame.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, replace

import numpy as np

from fast_warp.teleop.schema import Frame

REJECT_KINDS = ("joint_limits", "root_range", "root_jump")


@dataclass
class PlausibilityConfig:
    joint_margin: float = 0.1  # rad beyond the joint range still accepted (clamped onto the range)
    max_root_xy: float = 1000.0  # m from the publisher's origin (float32 still resolves 0.1 mm there)
    min_root_z: float = -0.5  # m
    max_root_z: float = 3.0  # m
    max_root_speed: float = 10.0  # m/s between consecutive accepted frames (a sprint is ~10 m/s)


@functools.cache
def joint_range() -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) of the G1's 29 hinge joints, robot.JOINT_NAMES order, from the MuJoCo model."""
    from fast_warp.sim.scene import build_model

    r = build_model().jnt_range[1:]  # joint 0 is the free root
    return r[:, 0].copy(), r[:, 1].copy()


def check_frame(
    frame: Frame, prev: Frame | None, cfg: PlausibilityConfig, min_dt: float
) -> tuple[Frame | None, str | None]:
    """(frame with joints clamped onto their range, None) or (None, rejection kind).

    ``prev``: the previous accepted frame of the same stream (None for a stream's first frame);
    ``min_dt``: floor of the timestamp difference, so a bad publisher clock cannot fake a huge speed."""
    lo, hi = joint_range()
    q = frame.joint_pos
    if ((q < lo - cfg.joint_margin) | (q > hi + cfg.joint_margin)).any():
        return None, "joint_limits"
    p = frame.root_pos
    if np.hypot(p[0], p[1]) > cfg.max_root_xy or not cfg.min_root_z <= p[2] <= cfg.max_root_z:
        return None, "root_range"
    if prev is not None:
        dt = max((frame.timestamp_ns - prev.timestamp_ns) / 1e9, min_dt)
        if float(np.linalg.norm(p.astype(np.float64) - prev.root_pos)) > cfg.max_root_speed * dt:
            return None, "root_jump"
    return replace(frame, joint_pos=np.clip(q, lo, hi).astype(np.float32)), None
