"""Foot locking: move a clip's root so that the feet it marks in contact do not slide.

Retargeting a person onto the G1 keeps the person's root path but not their stride: the robot's legs
are shorter, so a retargeted walk's planted feet skate forward (TWIST2's walks: 0.23 m/s median, 8x
G1 Moves; ``python -m fast_warp.motions inspect``). A physical robot that copies the joint angles with
planted feet then falls behind the reference root. Foot locking shifts the root horizontally, frame by
frame, by minus the mean horizontal displacement of the feet in contact on both frames. The joint
angles and the root's height and orientation stay as they are, so the legs explain all of the
horizontal travel (a walk travels less). Pure translation moves every body alike, so one pass puts the
planted feet still; the contact masks are recomputed afterwards and a second pass takes what they
change (``passes``).
"""

from __future__ import annotations

import numpy as np

from fast_warp import robot
from fast_warp.motions.augment import Kinematics
from fast_warp.motions.format import Motion
from fast_warp.motions.inspect import FEET

__all__ = ["lock_feet"]


def root_correction(motion: Motion) -> np.ndarray:
    """(T, 2) horizontal root shift that stops the contact feet of ``motion`` sliding (0 at frame 0)."""
    feet = motion.body_pos_w[:, [robot.body_index(f) for f in FEET], :2]  # (T, 2 feet, 2)
    step = np.diff(feet, axis=0)  # (T-1, 2, 2): each foot's displacement between frames
    planted = (motion.contact[1:] > 0.5) & (motion.contact[:-1] > 0.5)  # in contact on both frames
    count = planted.sum(axis=1, keepdims=True)
    slide = (step * planted[..., None]).sum(axis=1) / np.maximum(count, 1)  # mean over planted feet
    return np.concatenate([np.zeros((1, 2)), -np.cumsum(slide, axis=0)])


def lock_feet(motion: Motion, passes: int = 2) -> Motion:
    """``motion`` re-annotated with its root shifted so that its planted feet stay put (module docstring);
    the shift is recorded in ``preprocessing``."""
    kin = Kinematics.from_motion(motion)
    pos, out = kin.root_pos.copy(), motion
    for _ in range(passes):
        shift = root_correction(out)
        pos[:, :2] += shift
        out = Kinematics(kin.name, pos, kin.root_quat, kin.joint_pos, kin.fps, kin.preprocessing).annotate(
            source=motion.source, licence=motion.licence, floor_warn_depth=None
        )
    before = float(np.linalg.norm(kin.root_pos[-1, :2] - kin.root_pos[0, :2]))
    after = float(np.linalg.norm(pos[-1, :2] - pos[0, :2]))
    out.preprocessing = [
        *kin.preprocessing,
        f"foot lock: root moved so planted feet do not slide (travel {before:.2f} -> {after:.2f} m)",
    ]
    return out
