"""All motion clips concatenated into flat device arrays, built once (read by kernels/reference.py)."""

from __future__ import annotations

import os
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import warp as wp

from fast_warp.motions.annotate import TARGET_FPS
from fast_warp.motions.format import ARRAY_FIELDS, Motion, MotionFormatError, load_motion
from fast_warp.npquat import quat_slerp

# Warp dtype per field; 3-/4-vectors become wp.vec3 / wp.quat (wp.quat holds wxyz here!).
_WARP_DTYPE = {
    "joint_pos": wp.float32,
    "joint_vel": wp.float32,
    "body_pos_w": wp.vec3,
    "body_quat_w": wp.quat,
    "body_lin_vel_w": wp.vec3,
    "body_ang_vel_w": wp.vec3,
    "com_w": wp.vec3,
    "cop_w": wp.vec3,
    "contact": wp.float32,
}


class MotionLibrary:
    """Clips concatenated along frames (F frames in total, M clips), as Warp arrays on one device.

    Warp arrays (attribute = field name):
      joint_pos, joint_vel      (F, 29) float32, robot.JOINT_NAMES order
      body_pos_w                (F, 30) vec3, robot.BODY_NAMES order (no world body)
      body_quat_w               (F, 30) quat, **wxyz** component order (never use wp.quat_* on it)
      body_lin_vel_w            (F, 30) vec3, body frame origin, world frame
      body_ang_vel_w            (F, 30) vec3, world frame
      com_w, cop_w              (F,) vec3
      contact                   (F, 2) float32 0/1, left, right foot
      clip_start, clip_length   (M,) int32: clip m is frames clip_start[m] + [0, clip_length[m])
    Plus ``fps`` (50.0), ``names`` (M str), ``durations`` (M,) float64 seconds, and ``torch``: a
    namespace of ``wp.to_torch`` views of every array above (same memory, e.g. body_pos_w (F, 30, 3)).
    Frame lookup at (clip, t seconds): t clamped to [0, duration], linear interpolation between the
    two neighbouring frames for every field (contact too), slerp for body_quat_w.
    """

    def __init__(self, motions: list[Motion], device: str | None = None):
        if not motions:
            raise MotionFormatError("MotionLibrary: no motions given (empty set)")
        for m in motions:
            m.validate()
            if abs(m.fps - TARGET_FPS) > 1e-6:
                raise MotionFormatError(
                    f"MotionLibrary: motion {m.name!r} is at {m.fps} fps, need {TARGET_FPS}"
                )
        self.device = wp.get_device(device)
        self.fps = TARGET_FPS
        self.names = [m.name for m in motions]
        lengths = np.array([m.num_frames for m in motions], dtype=np.int32)
        starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int32)
        self.durations = (lengths - 1) / self.fps
        self.host = {name: np.concatenate([getattr(m, name) for m in motions]) for name in ARRAY_FIELDS}
        self.host["clip_start"], self.host["clip_length"] = starts, lengths
        views = {}
        for name, values in self.host.items():
            dtype = _WARP_DTYPE.get(name, wp.int32)
            array = wp.array(values, dtype=dtype, device=self.device)
            setattr(self, name, array)
            views[name] = wp.to_torch(array)
        self.torch = SimpleNamespace(**views)

    @classmethod
    def from_motions(cls, motions: list[Motion], device: str | None = None) -> MotionLibrary:
        """Library of ``motions`` on ``device`` (same as the constructor)."""
        return cls(motions, device)

    @classmethod
    def from_files(cls, paths: str | os.PathLike | list, device: str | None = None) -> MotionLibrary:
        """Load npz motion files: a list of files, or a directory (all ``*.npz`` in it, sorted)."""
        if isinstance(paths, str | os.PathLike):
            root = Path(paths)
            if not root.is_dir():
                raise MotionFormatError(f"MotionLibrary: {root} is not a directory (pass a list for files)")
            paths = sorted(root.glob("*.npz"))
            if not paths:
                raise MotionFormatError(f"MotionLibrary: no *.npz motion files in {root}")
        return cls([load_motion(p) for p in paths], device)

    @property
    def num_clips(self) -> int:
        """Number of clips."""
        return len(self.names)

    @property
    def num_frames(self) -> int:
        """Total frames over all clips."""
        return int(self.host["clip_length"].sum())

    def clip_index(self, name: str) -> int:
        """Clip id of the clip ``name`` (KeyError when absent)."""
        if name not in self.names:
            raise KeyError(f"no clip named {name!r} in the library")
        return self.names.index(name)

    def frame_numpy(self, clip: int, time: float) -> dict[str, np.ndarray]:
        """float64 reference lookup of every field at ``time`` seconds into ``clip`` (see class doc)."""
        if not 0 <= clip < self.num_clips:
            raise IndexError(f"clip {clip} out of range [0, {self.num_clips})")
        length = int(self.host["clip_length"][clip])
        position = float(np.clip(time, 0.0, self.durations[clip])) * self.fps
        i0 = min(int(np.floor(position)), length - 2)
        alpha = position - i0
        f0 = int(self.host["clip_start"][clip]) + i0
        out = {}
        for name in ARRAY_FIELDS:
            a, b = (self.host[name][f].astype(np.float64) for f in (f0, f0 + 1))
            out[name] = (
                quat_slerp(a, b, np.full(a.shape[:-1], alpha))
                if name == "body_quat_w"
                else a + alpha * (b - a)
            )
        return out
