"""The motion file: one annotated clip at 50 fps, stored as an npz (schema in docs/CONTRACTS.md).

Arrays are float32; metadata lives in a JSON string array ``meta``. Loading validates
everything and names the field and first bad frame on failure.
"""

from __future__ import annotations

import functools
import json
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fast_warp import robot
from fast_warp.npz_io import atomic_savez

SCHEMA_VERSION = 1
QUAT_NORM_TOL = 1e-3

NJ, NB = robot.NUM_JOINTS, robot.NUM_BODIES
# Field name -> per-frame shape.
ARRAY_FIELDS: dict[str, tuple[int, ...]] = {
    "joint_pos": (NJ,),
    "joint_vel": (NJ,),
    "body_pos_w": (NB, 3),
    "body_quat_w": (NB, 4),
    "body_lin_vel_w": (NB, 3),
    "body_ang_vel_w": (NB, 3),
    "com_w": (3,),
    "cop_w": (3,),
    "contact": (2,),
}


# Physical plausibility bounds (real mocap and video retargets stay far inside: joint-range excess
# <= 0.02 rad, root <= 6 m/s, any body <= 10 m/s over G1 Moves, ASAP, TWIST2 and kimodo).
JOINT_LIMIT_MARGIN = 0.25  # rad beyond the G1 model's joint range
MAX_ROOT_SPEED = 15.0  # m/s, pelvis
MAX_BODY_SPEED = 30.0  # m/s, any body


@functools.cache
def joint_ranges() -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) of the 29 joints from the G1 model (MJCF ranges)."""
    from fast_warp.sim.scene import build_model  # mujoco: only once a motion is validated

    lo, hi = build_model().jnt_range[1:].T
    return lo.copy(), hi.copy()


class MotionFormatError(ValueError):
    """A motion (file or in-memory) violates the schema; the message names field and frame."""


def _first_bad_frame(bad: np.ndarray) -> int:
    """Index of the first frame with any True entry in a (T, ...) mask."""
    return int(np.argmax(bad.reshape(bad.shape[0], -1).any(axis=1)))


def _first_bad_cell(bad: np.ndarray) -> tuple[int, int]:
    """(frame, column) of the first True entry of a (T, N) mask."""
    t = _first_bad_frame(bad)
    return t, int(np.argmax(bad[t]))


@dataclass
class Motion:
    """A reference clip at 50 fps in the G1's joint and body order, with its derived quantities
    (velocities, CoM, CoP, foot contacts) and provenance. Shapes and frames are in the field comments.
    """

    name: str
    joint_pos: np.ndarray  # (T,29) float32, robot.JOINT_NAMES order
    joint_vel: np.ndarray  # (T,29)
    body_pos_w: np.ndarray  # (T,30,3) robot.BODY_NAMES order (no world body)
    body_quat_w: np.ndarray  # (T,30,4) wxyz, unit norm
    body_lin_vel_w: np.ndarray  # (T,30,3) velocity of the body frame origin, world frame
    body_ang_vel_w: np.ndarray  # (T,30,3) world frame
    com_w: np.ndarray  # (T,3) whole-body centre of mass
    cop_w: np.ndarray  # (T,3) reference centre of pressure (ground, z = 0)
    contact: np.ndarray  # (T,2) 0/1 float32: left, right foot
    fps: float = 50.0
    source: str = ""
    licence: str = ""
    fps_origin: float = 50.0
    preprocessing: list[str] = field(default_factory=list)

    @property
    def num_frames(self) -> int:
        """Number of frames T."""
        return int(self.joint_pos.shape[0])

    @property
    def duration(self) -> float:
        """Seconds from the first to the last frame."""
        return (self.num_frames - 1) / self.fps

    def validate(self) -> None:
        """Raise MotionFormatError naming the first problem (field, frame, shape)."""
        where = f"motion {self.name!r}"
        if not isinstance(self.fps, int | float) or not np.isfinite(self.fps) or self.fps <= 0:
            raise MotionFormatError(f"{where}: fps must be a positive number, got {self.fps!r}")
        num_frames = None
        for name, frame_shape in ARRAY_FIELDS.items():
            a = getattr(self, name)
            if not isinstance(a, np.ndarray):
                raise MotionFormatError(f"{where}: field {name!r} is {type(a).__name__}, expected np.ndarray")
            if a.dtype != np.float32:
                raise MotionFormatError(f"{where}: field {name!r} has dtype {a.dtype}, expected float32")
            if a.ndim != 1 + len(frame_shape) or a.shape[1:] != frame_shape:
                expected = ", ".join(map(str, frame_shape))
                raise MotionFormatError(f"{where}: field {name!r} has shape {a.shape}, want (T, {expected})")
            if num_frames is None:
                num_frames = a.shape[0]
                if num_frames < 2:
                    raise MotionFormatError(f"{where}: field {name!r} has {num_frames} frames, need >= 2")
            elif a.shape[0] != num_frames:
                raise MotionFormatError(
                    f"{where}: field {name!r} has {a.shape[0]} frames but joint_pos has {num_frames}"
                )
            bad = ~np.isfinite(a)
            if bad.any():
                frame = _first_bad_frame(bad)
                raise MotionFormatError(f"{where}: field {name!r} is not finite at frame {frame}")
        norm_err = np.abs(np.linalg.norm(self.body_quat_w, axis=-1) - 1.0)
        bad = norm_err >= QUAT_NORM_TOL
        if bad.any():
            t, b = _first_bad_cell(bad)
            raise MotionFormatError(
                f"{where}: field 'body_quat_w' has a non-unit quaternion at frame {t} "
                f"(body {robot.BODY_NAMES[b]!r}, |norm-1| = {norm_err[t, b]:.3g} >= {QUAT_NORM_TOL})"
            )
        bad = (self.contact != 0.0) & (self.contact != 1.0)
        if bad.any():
            raise MotionFormatError(f"{where}: field 'contact' is not 0/1 at frame {_first_bad_frame(bad)}")
        bad = np.abs(self.cop_w[:, 2]) > 1e-4
        if bad.any():
            frame = _first_bad_frame(bad)
            raise MotionFormatError(f"{where}: field 'cop_w' is off the ground (z != 0) at frame {frame}")
        self._validate_physics(where)

    def _validate_physics(self, where: str) -> None:
        """Finite but impossible data (joints at 1e30 rad, a root at 100 m/s) would reach the policy's
        normaliser and end training with a cryptic error: refuse it here, naming joint/body and frame."""
        lo, hi = joint_ranges()
        excess = np.maximum(self.joint_pos - hi, lo - self.joint_pos)
        bad = excess > JOINT_LIMIT_MARGIN
        if bad.any():
            t, j = _first_bad_cell(bad)
            raise MotionFormatError(
                f"{where}: field 'joint_pos' puts {robot.JOINT_NAMES[j]} at {self.joint_pos[t, j]:.4g} rad "
                f"at frame {t}, {excess[t, j]:.3g} rad outside its range [{lo[j]:.3f}, {hi[j]:.3f}] "
                f"(margin {JOINT_LIMIT_MARGIN} rad)"
            )
        speed = np.linalg.norm(self.body_lin_vel_w, axis=-1)  # (T, B)
        root = robot.body_index(robot.ROOT_BODY)
        for mask, what, bound in (
            (speed[:, root : root + 1] > MAX_ROOT_SPEED, "the root", MAX_ROOT_SPEED),
            (speed > MAX_BODY_SPEED, "body {b}", MAX_BODY_SPEED),
        ):
            if mask.any():
                t, b = _first_bad_cell(mask)
                b = root if mask.shape[1] == 1 else b
                name = what.format(b=repr(robot.BODY_NAMES[b]))
                raise MotionFormatError(
                    f"{where}: field 'body_lin_vel_w' moves {name} at {speed[t, b]:.4g} m/s at frame {t} "
                    f"(bound {bound:g} m/s)"
                )

    def meta(self) -> dict:
        """JSON-serialisable metadata (schema version, provenance, joint and body names) stored with the
        arrays.
        """
        return {
            "schema_version": SCHEMA_VERSION,
            "name": self.name,
            "source": self.source,
            "licence": self.licence,
            "fps": float(self.fps),
            "fps_origin": float(self.fps_origin),
            "preprocessing": list(self.preprocessing),
            "joint_names": list(robot.JOINT_NAMES),
            "body_names": list(robot.BODY_NAMES),
        }

    def save(self, path: str | os.PathLike) -> None:
        """Validate, then write atomically (temp file in the same folder + os.replace)."""
        self.validate()
        atomic_savez(path, self.meta(), {name: getattr(self, name) for name in ARRAY_FIELDS})


def _read_meta(data, where: str) -> dict:
    if "meta" not in data:
        raise MotionFormatError(f"{where}: missing field 'meta'")
    try:
        meta = json.loads(str(data["meta"]))
    except (ValueError, TypeError) as e:
        raise MotionFormatError(f"{where}: field 'meta' is not a JSON string: {e}") from None
    if not isinstance(meta, dict):
        raise MotionFormatError(f"{where}: field 'meta' must be a JSON object")
    for key in ("schema_version", "name", "fps", "joint_names", "body_names"):
        if key not in meta:
            raise MotionFormatError(f"{where}: meta is missing {key!r}")
    if meta["schema_version"] != SCHEMA_VERSION:
        raise MotionFormatError(
            f"{where}: meta 'schema_version' is {meta['schema_version']!r}, this code reads {SCHEMA_VERSION}"
        )
    for key, expected in (("joint_names", robot.JOINT_NAMES), ("body_names", robot.BODY_NAMES)):
        got = tuple(meta[key])
        if got != expected:
            diff = next((i for i, (a, b) in enumerate(zip(got, expected, strict=False)) if a != b), None)
            if diff is None:
                detail = f"{len(got)} names, expected {len(expected)}"
            else:
                detail = f"first difference at index {diff}: {got[diff]!r} != {expected[diff]!r}"

            raise MotionFormatError(f"{where}: meta {key!r} differs from fast_warp.robot ({detail})")
    return meta


MAX_FRAMES = 360_000  # frames per motion file (2 h at 50 fps); checked before any array is decompressed


def check_npz_headers(path: Path, max_frames: int = MAX_FRAMES) -> None:
    """Read only the npy headers inside the npz and refuse a field larger than ``max_frames`` frames of
    its schema shape, so a small hostile file cannot expand to gigabytes (the schema itself is checked
    after loading, with the field and frame named)."""
    where = str(path)
    try:
        with zipfile.ZipFile(path) as z:
            names = set(z.namelist())
            for name, frame_shape in ARRAY_FIELDS.items():
                if f"{name}.npy" not in names:
                    continue  # reported as a missing field later
                with z.open(f"{name}.npy") as f:
                    major, _ = np.lib.format.read_magic(f)
                    read = (
                        np.lib.format.read_array_header_1_0
                        if major == 1
                        else np.lib.format.read_array_header_2_0
                    )
                    shape, _, dtype = read(f)
                elements = int(np.prod(shape, dtype=np.int64))
                if elements * dtype.itemsize > max_frames * int(np.prod(frame_shape)) * 4:  # float32 schema
                    raise MotionFormatError(
                        f"{where}: field {name!r} of shape {shape} exceeds the cap of {max_frames} frames "
                        "(format.MAX_FRAMES)"
                    )
    except MotionFormatError:
        raise
    except (zipfile.BadZipFile, OSError, ValueError) as e:
        raise MotionFormatError(f"{where}: not a readable npz file: {e}") from None


def load_motion(path: str | os.PathLike) -> Motion:
    """Read and validate a motion npz; raise MotionFormatError naming file, field and frame."""
    path = Path(path)
    where = str(path)
    check_npz_headers(path)
    try:
        data = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as e:
        raise MotionFormatError(f"{where}: not a readable npz file: {e}") from None
    with data:
        meta = _read_meta(data, where)
        arrays = {}
        for name in ARRAY_FIELDS:
            if name not in data:
                raise MotionFormatError(f"{where}: missing field {name!r}")
            arrays[name] = data[name]
    motion = Motion(
        name=str(meta["name"]),
        fps=float(meta["fps"]),
        source=str(meta.get("source", "")),
        licence=str(meta.get("licence", "")),
        fps_origin=float(meta.get("fps_origin", meta["fps"])),
        preprocessing=[str(s) for s in meta.get("preprocessing", [])],
        **arrays,
    )
    try:
        motion.validate()
    except MotionFormatError as e:
        raise MotionFormatError(f"{where}: {e}") from None
    return motion
