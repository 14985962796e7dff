"""Where published frames come from: anything with ``next_frame() -> Frame | None`` (None = finished)."""

from __future__ import annotations

from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from fast_warp import robot
from fast_warp.motions.format import Motion, load_motion
from fast_warp.teleop.schema import Frame

KEYPOINT_BODIES = robot.ACTOR_KEYPOINT_BODIES  # key points a motion source attaches (ankles, wrists)


@runtime_checkable
class FrameSource(Protocol):
    def next_frame(self) -> Frame | None: ...


def resolve_motion_path(spec: str) -> Path:
    """A motion file path, or the name of a bundled stable clip (e.g. ``walk_in_place``)."""
    path = Path(spec).expanduser()
    if path.is_file():
        return path
    from fast_warp.motions.synth import bundled_motion_dir

    bundled = bundled_motion_dir("stable") / f"{spec.removesuffix('.npz')}.npz"
    if bundled.is_file():
        return bundled
    raise FileNotFoundError(f"no motion file {spec!r} (and no bundled stable clip of that name)")


class MotionSource:
    """Plays a motion's frames in order, optionally looping (a loop restarts the clip: one jump)."""

    def __init__(self, motion: Motion, loop: bool = False, keypoints: bool = True):
        self.motion, self.loop, self.keypoints = motion, loop, keypoints
        self._kp = robot.body_indices(KEYPOINT_BODIES)
        self.index = 0

    @classmethod
    def from_spec(cls, spec: str, loop: bool = False, keypoints: bool = True) -> MotionSource:
        return cls(load_motion(resolve_motion_path(spec)), loop, keypoints)

    def next_frame(self) -> Frame | None:
        m = self.motion
        if self.index >= m.num_frames:
            if not self.loop:
                return None
            self.index = 0
        i = self.index
        self.index += 1
        kp = m.body_pos_w[i, self._kp].astype(np.float32) if self.keypoints else None
        return Frame(m.body_pos_w[i, 0], m.body_quat_w[i, 0], m.joint_pos[i], kp)
