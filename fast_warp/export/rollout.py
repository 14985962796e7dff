"""The rollout record: what eval/play write and the USD/video exporters read.

W worlds × T frames of body poses (robot.BODY_NAMES order, wxyz quaternions) and qpos, with an
optional reference (drawn as a ghost) and optional CoM, CoP and foot contacts. Stored as an npz
(float32 arrays + a JSON ``meta`` string); validation names the field, world and frame.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field

import numpy as np

from fast_warp import robot
from fast_warp.npz_io import atomic_savez

ROLLOUT_FORMAT = "fast_warp.rollout"
ROLLOUT_SCHEMA_VERSION = 1
QUAT_NORM_TOL = 1e-3
NQ = 7 + robot.NUM_JOINTS
NB = robot.NUM_BODIES

# Array field -> per-(world, frame) shape. The first three are required.
ARRAY_FIELDS: dict[str, tuple[int, ...]] = {
    "body_pos_w": (NB, 3),
    "body_quat_w": (NB, 4),
    "qpos": (NQ,),
    "ref_body_pos_w": (NB, 3),
    "ref_body_quat_w": (NB, 4),
    "ref_qpos": (NQ,),
    "com_w": (3,),
    "cop_w": (3,),
    "contact": (2,),
}
REQUIRED = ("body_pos_w", "body_quat_w", "qpos")
REFERENCE = ("ref_body_pos_w", "ref_body_quat_w", "ref_qpos")


class RolloutError(ValueError):
    """A rollout (file or in-memory) is malformed; the message names the field."""


@dataclass
class Rollout:
    fps: float
    body_pos_w: np.ndarray  # (W,T,30,3) body frame origins, world frame
    body_quat_w: np.ndarray  # (W,T,30,4) wxyz
    qpos: np.ndarray  # (W,T,36) free-joint root (pos, wxyz quat) + 29 joints, for video
    ref_body_pos_w: np.ndarray | None = None  # reference (ghost), same shapes; all three or none
    ref_body_quat_w: np.ndarray | None = None
    ref_qpos: np.ndarray | None = None
    com_w: np.ndarray | None = None  # (W,T,3) whole-body centre of mass
    cop_w: np.ndarray | None = None  # (W,T,3) centre of pressure
    contact: np.ndarray | None = None  # (W,T,2) left/right foot contact in [0, 1]
    names: list[str] = field(default_factory=list)  # one label per world (e.g. clip name), or empty

    def __post_init__(self) -> None:
        for name in ARRAY_FIELDS:
            a = getattr(self, name)
            if a is not None:
                setattr(self, name, np.asarray(a, dtype=np.float32))
        self.names = [str(n) for n in self.names]
        self.validate()

    @property
    def num_worlds(self) -> int:
        return int(self.body_pos_w.shape[0])

    @property
    def num_frames(self) -> int:
        return int(self.body_pos_w.shape[1])

    @property
    def has_reference(self) -> bool:
        return self.ref_body_pos_w is not None

    def validate(self) -> None:
        """Raise RolloutError naming the first bad field (missing, shape, empty, non-finite, range)."""
        if not isinstance(self.fps, int | float) or not np.isfinite(self.fps) or self.fps <= 0:
            raise RolloutError(f"rollout: fps must be a positive number, got {self.fps!r}")
        present = [n for n in REFERENCE if getattr(self, n) is not None]
        if present and len(present) != len(REFERENCE):
            raise RolloutError(
                f"rollout: reference fields must be given together {REFERENCE}, got only {present}"
            )
        lead = None
        for name, frame_shape in ARRAY_FIELDS.items():
            a = getattr(self, name)
            if a is None:
                if name in REQUIRED:
                    raise RolloutError(f"rollout: field {name!r} is required")
                continue
            expected = f"(W, T, {', '.join(map(str, frame_shape))})"
            if a.ndim != 2 + len(frame_shape) or a.shape[2:] != frame_shape:
                raise RolloutError(f"rollout: field {name!r} has shape {a.shape}, expected {expected}")
            if lead is None:
                lead = a.shape[:2]
                if a.shape[0] == 0 or a.shape[1] == 0:
                    raise RolloutError(
                        f"rollout: field {name!r} is empty (shape {a.shape}): no worlds or frames"
                    )
            elif a.shape[:2] != lead:
                raise RolloutError(
                    f"rollout: field {name!r} has (W, T) = {a.shape[:2]}, body_pos_w has {lead}"
                )
            bad = ~np.isfinite(a)
            if bad.any():
                w, t = np.argwhere(bad)[0][:2]
                raise RolloutError(f"rollout: field {name!r} is not finite at world {w}, frame {t}")
        for name in ("body_quat_w", "ref_body_quat_w"):
            q = getattr(self, name)
            if q is None:
                continue
            err = np.abs(np.linalg.norm(q, axis=-1) - 1.0)
            if (err >= QUAT_NORM_TOL).any():
                w, t, b = np.argwhere(err >= QUAT_NORM_TOL)[0]
                raise RolloutError(
                    f"rollout: field {name!r} has a non-unit quaternion at world {w}, frame {t} "
                    f"(body {robot.BODY_NAMES[b]!r}, |norm-1| = {err[w, t, b]:.3g})"
                )
        if self.contact is not None and ((self.contact < 0) | (self.contact > 1)).any():
            raise RolloutError("rollout: field 'contact' has values outside [0, 1]")
        if self.names and len(self.names) != lead[0]:
            raise RolloutError(f"rollout: field 'names' has {len(self.names)} entries for {lead[0]} worlds")

    def select(self, worlds: list[int] | tuple[int, ...] | np.ndarray) -> Rollout:
        """A rollout with only the given worlds (in that order)."""
        idx = np.asarray(worlds, dtype=np.int64).reshape(-1)
        if idx.size == 0 or (idx < 0).any() or (idx >= self.num_worlds).any():
            raise RolloutError(f"rollout: worlds {idx.tolist()} out of range for {self.num_worlds} worlds")
        arrays = {n: None if getattr(self, n) is None else getattr(self, n)[idx] for n in ARRAY_FIELDS}
        names = [self.names[i] for i in idx] if self.names else []
        return Rollout(fps=self.fps, names=names, **arrays)

    @classmethod
    def from_motion(cls, motion) -> Rollout:
        """A reference clip (fast_warp.motions.Motion) as a one-world rollout without ghost."""
        root_pos, root_quat = motion.body_pos_w[:, 0], motion.body_quat_w[:, 0]
        qpos = np.concatenate([root_pos, root_quat, motion.joint_pos], axis=-1)
        return cls(
            fps=float(motion.fps),
            body_pos_w=motion.body_pos_w[None],
            body_quat_w=motion.body_quat_w[None],
            qpos=qpos[None],
            com_w=motion.com_w[None],
            cop_w=motion.cop_w[None],
            contact=motion.contact[None],
            names=[motion.name],
        )

    def meta(self) -> dict:
        return {
            "format": ROLLOUT_FORMAT,
            "schema_version": ROLLOUT_SCHEMA_VERSION,
            "fps": float(self.fps),
            "names": list(self.names),
            "body_names": list(robot.BODY_NAMES),
        }

    def save(self, path: str | os.PathLike) -> None:
        """Validate, then write atomically (temp file in the same folder + os.replace)."""
        self.validate()
        arrays = {n: getattr(self, n) for n in ARRAY_FIELDS if getattr(self, n) is not None}
        atomic_savez(path, self.meta(), arrays)

    @classmethod
    def load(cls, path: str | os.PathLike) -> Rollout:
        """Read and validate a rollout npz; errors name the file and field."""
        where = str(path)
        try:
            data = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as e:
            raise RolloutError(f"{where}: not a readable npz file: {e}") from None
        with data:
            meta = _read_meta(data, where)
            arrays = {n: data[n] for n in ARRAY_FIELDS if n in data}
        try:
            return cls(fps=float(meta["fps"]), names=list(meta.get("names", [])), **arrays)
        except RolloutError as e:
            raise RolloutError(f"{where}: {e}") from None


def _read_meta(data, where: str) -> dict:
    try:
        meta = json.loads(str(data["meta"])) if "meta" in data else None
    except (ValueError, TypeError) as e:
        raise RolloutError(f"{where}: field 'meta' is not a JSON string: {e}") from None
    if not isinstance(meta, dict) or meta.get("format") != ROLLOUT_FORMAT:
        raise RolloutError(f"{where}: not a rollout file (meta 'format' != {ROLLOUT_FORMAT!r})")
    if meta.get("schema_version") != ROLLOUT_SCHEMA_VERSION:
        raise RolloutError(
            f"{where}: meta 'schema_version' is {meta.get('schema_version')!r}, this code reads "
            f"{ROLLOUT_SCHEMA_VERSION}"
        )
    if tuple(meta.get("body_names", ())) != robot.BODY_NAMES:
        raise RolloutError(f"{where}: meta 'body_names' differs from fast_warp.robot.BODY_NAMES")
    if "fps" not in meta:
        raise RolloutError(f"{where}: meta is missing 'fps'")
    return meta


def is_rollout_file(path: str | os.PathLike) -> bool:
    """True if the npz carries rollout metadata (else it is taken for a motion file)."""
    try:
        with np.load(path, allow_pickle=False) as data:
            return "meta" in data and json.loads(str(data["meta"])).get("format") == ROLLOUT_FORMAT
    except (OSError, ValueError, AttributeError):
        return False


def load_rollout_or_motion(path: str | os.PathLike) -> Rollout:
    """A rollout npz as is, or a motion npz (fast_warp.motions format) as a one-world rollout."""
    if is_rollout_file(path):
        return Rollout.load(path)
    from fast_warp.motions.format import load_motion

    return Rollout.from_motion(load_motion(path))
