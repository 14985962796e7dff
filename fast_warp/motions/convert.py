"""Readers for external motion formats -> annotated Motion (root + joints, then ``annotate``).

Formats: Unitree LAFAN1-G1 CSV (.csv/.csv.gz, 30 fps, root xyz + quaternion xyzw + 29 joints),
TWIST2/GMT/GMR pickles (restricted unpickler: numpy arrays and builtins only), mjlab/BeyondMimic
npz (root re-derived from the pelvis body, everything else re-annotated) and JSON clips
(humanoid-policy-viewer style, root quaternion wxyz). Quaternions leave here as wxyz.
"""

from __future__ import annotations

import io
import json
import pickle
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fast_warp import robot
from fast_warp.motions.annotate import ContactConfig, annotate
from fast_warp.motions.format import Motion, MotionFormatError

FORMATS = ("auto", "lafan_csv", "pkl", "npz", "json")
LAFAN_LICENCE = "CC BY-NC-ND 4.0 (LAFAN1, Ubisoft La Forge); Unitree retarget"
TWIST2_LICENCE = "MIT (amazon-far/TWIST2)"

# GMT's 23-DoF order: 12 leg, 3 waist, 4 per arm (shoulder pitch/roll/yaw, elbow); no wrists.
GMT_23_JOINTS: tuple[str, ...] = robot.JOINT_NAMES[:19] + robot.JOINT_NAMES[22:26]


@dataclass
class ConvertConfig:
    max_root_speed: float = 15.0  # m/s; a larger root jump between frames is corrupt (0.5 m/frame at 30 fps)
    max_edge_frames: int = 5  # corrupt frames trimmed at either end; more, or any inside, is an error
    # rad/s; an end frame whose root turns faster is corrupt (the TWIST2 walks 001/005/007 start with
    # a 14-18 rad/s turn; elsewhere in those clips the root stays below 7.5 rad/s). Inner frames may spin.
    max_edge_root_ang_speed: float = 10.0
    contact: ContactConfig = field(default_factory=ContactConfig)


@dataclass
class RawClip:
    """Root trajectory and joints before annotation, quaternions wxyz."""

    name: str
    root_pos: np.ndarray  # (T, 3)
    root_quat: np.ndarray  # (T, 4) wxyz, not necessarily unit norm
    joint_pos: np.ndarray  # (T, 29)
    fps: float
    source: str = ""
    licence: str = ""
    preprocessing: list[str] = field(default_factory=list)


def xyzw_to_wxyz(q: np.ndarray) -> np.ndarray:
    return np.roll(np.asarray(q, dtype=np.float64), 1, axis=-1)


def clip_name(path: Path) -> str:
    name = path.name
    for suffix in (".gz", ".csv", ".pkl", ".npz", ".json"):
        name = name.removesuffix(suffix)
    return name


def _array(where: str, key: str, value, shape_tail: tuple[int, ...] | None = None) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise MotionFormatError(f"{where}: field {key!r} is not numeric: {e}") from None
    if shape_tail is not None and (a.ndim != 1 + len(shape_tail) or a.shape[1:] != shape_tail):
        want = ", ".join(map(str, shape_tail))
        raise MotionFormatError(f"{where}: field {key!r} has shape {a.shape}, want (T, {want})")
    return a


def _require(where: str, data, keys: tuple[str, ...]) -> None:
    missing = [k for k in keys if k not in data]
    if missing:
        raise MotionFormatError(f"{where}: missing field(s) {missing}")


# ---------------------------------------------------------------------------- LAFAN1-G1 CSV
def read_lafan_csv(path: Path, fps: float = 30.0) -> RawClip:
    try:
        data = np.loadtxt(path, delimiter=",", ndmin=2)
    except ValueError as e:
        raise MotionFormatError(f"{path}: not a numeric CSV: {e}") from None
    if data.shape[1] != 7 + robot.NUM_JOINTS:
        raise MotionFormatError(f"{path}: {data.shape[1]} columns, LAFAN1-G1 CSV has 36 (xyz, quat xyzw, 29)")
    return RawClip(
        name=clip_name(path),
        root_pos=data[:, :3],
        root_quat=xyzw_to_wxyz(data[:, 3:7]),
        joint_pos=data[:, 7:],
        fps=fps,
        source=f"Unitree LAFAN1-G1 retarget CSV {path.name}",
        licence=LAFAN_LICENCE,
    )


# ---------------------------------------------------------------------------- pickles
_SAFE_GLOBALS = {
    ("numpy.core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"),
    ("numpy._core.multiarray", "scalar"),
    ("numpy", "ndarray"),
    ("numpy", "dtype"),
    ("_codecs", "encode"),  # protocol-2 pickles store ndarray bytes as latin-1 strings
    *(
        ("builtins", n)
        for n in ("dict", "list", "tuple", "set", "frozenset", "int", "float", "str", "bytes", "bool")
    ),
}


class RestrictedUnpickler(pickle.Unpickler):
    """Unpickler that can rebuild numpy arrays and builtin containers and nothing else."""

    def find_class(self, module: str, name: str):
        if (module, name) not in _SAFE_GLOBALS:
            raise pickle.UnpicklingError(
                f"refusing to load {module}.{name}: motion pickles may hold only numpy arrays and builtins"
            )
        return super().find_class(module, name)


def safe_pickle_load(path: Path):
    try:
        return RestrictedUnpickler(io.BytesIO(path.read_bytes())).load()
    except pickle.UnpicklingError as e:
        raise MotionFormatError(f"{path}: {e}") from None


def _map_dof(where: str, dof_pos: np.ndarray) -> tuple[np.ndarray, list[str]]:
    if dof_pos.ndim != 2:
        raise MotionFormatError(
            f"{where}: field 'dof_pos' has shape {dof_pos.shape}, want (T, 29) or (T, 23)"
        )
    if dof_pos.shape[1] == robot.NUM_JOINTS:
        return dof_pos, []
    if dof_pos.shape[1] == len(GMT_23_JOINTS):
        joints = np.tile(robot.DEFAULT_JOINT_POS, (dof_pos.shape[0], 1))
        joints[:, [robot.JOINT_NAMES.index(n) for n in GMT_23_JOINTS]] = dof_pos
        return joints, ["23-DoF GMT joints mapped by name; wrists held at the default pose"]
    raise MotionFormatError(f"{where}: field 'dof_pos' has {dof_pos.shape[1]} columns, want 29 or 23 (GMT)")


def read_pkl(path: Path, fps: float | None = None) -> RawClip:
    data = safe_pickle_load(path)
    where = str(path)
    if not isinstance(data, dict):
        raise MotionFormatError(f"{where}: pickle holds a {type(data).__name__}, want a dict")
    _require(where, data, ("root_pos", "root_rot", "dof_pos") + (() if fps else ("fps",)))
    joints, steps = _map_dof(where, _array(where, "dof_pos", data["dof_pos"]))
    twist2_layout = joints.shape[1] == robot.NUM_JOINTS and not steps
    return RawClip(
        name=clip_name(path),
        root_pos=_array(where, "root_pos", data["root_pos"], (3,)),
        root_quat=xyzw_to_wxyz(_array(where, "root_rot", data["root_rot"], (4,))),
        joint_pos=joints,
        fps=float(fps or np.asarray(data["fps"]).reshape(-1)[0]),
        source=f"{'TWIST2' if twist2_layout else 'GMT'} pickle {path.name}",
        licence=TWIST2_LICENCE if twist2_layout else "",
        preprocessing=steps,
    )


# ---------------------------------------------------------------------------- mjlab npz
def _name_list(data, key: str) -> list[str] | None:
    return [str(n) for n in data[key].reshape(-1)] if key in data else None


def read_npz(path: Path, fps: float | None = None) -> RawClip:
    """mjlab/BeyondMimic npz: root from the pelvis body; joints remapped by ``joint_names`` if present."""
    where = str(path)
    try:
        data = dict(np.load(path, allow_pickle=False))
    except (OSError, ValueError) as e:
        raise MotionFormatError(f"{where}: not a readable npz (pickled objects are refused): {e}") from None
    if "meta" in data:  # our own format: names live in the JSON meta
        meta = json.loads(str(data["meta"]))
        data["body_names"], data["joint_names"] = np.array(meta["body_names"]), np.array(meta["joint_names"])
        fps = fps or float(meta["fps"])
    _require(where, data, ("joint_pos", "body_pos_w", "body_quat_w") + (() if fps else ("fps",)))
    body_pos = _array(where, "body_pos_w", data["body_pos_w"])
    body_quat = _array(where, "body_quat_w", data["body_quat_w"])
    if body_pos.ndim != 3 or body_pos.shape[2] != 3 or body_quat.shape != body_pos.shape[:2] + (4,):
        raise MotionFormatError(
            f"{where}: body_pos_w {body_pos.shape}, body_quat_w {body_quat.shape}; want (T, B, 3), (T, B, 4)"
        )
    body_names = _name_list(data, "body_names")
    if body_names is not None:
        if robot.ROOT_BODY not in body_names:
            raise MotionFormatError(f"{where}: 'body_names' has no {robot.ROOT_BODY!r}")
        root = body_names.index(robot.ROOT_BODY)
    elif body_pos.shape[1] == robot.NUM_BODIES:
        root = 0  # MuJoCo order without the world body
    else:
        raise MotionFormatError(
            f"{where}: {body_pos.shape[1]} bodies and no 'body_names'; can't tell which one is the pelvis"
        )
    joint_pos = _array(where, "joint_pos", data["joint_pos"])
    joint_names = _name_list(data, "joint_names")
    if joint_names is not None:
        missing = [n for n in robot.JOINT_NAMES if n not in joint_names]
        if missing:
            raise MotionFormatError(f"{where}: 'joint_names' lacks {missing}")
        joint_pos = joint_pos[:, [joint_names.index(n) for n in robot.JOINT_NAMES]]
    elif joint_pos.ndim != 2 or joint_pos.shape[1] != robot.NUM_JOINTS:
        raise MotionFormatError(f"{where}: field 'joint_pos' has shape {joint_pos.shape}, want (T, 29)")
    return RawClip(
        name=clip_name(path),
        root_pos=body_pos[:, root],
        root_quat=body_quat[:, root],
        joint_pos=joint_pos,
        fps=float(fps or np.asarray(data["fps"]).reshape(-1)[0]),
        source=f"mjlab npz {path.name}",
        preprocessing=["re-annotated from an mjlab npz (root = pelvis body)"],
    )


def export_mjlab_npz(motion: Motion, path: str | Path) -> None:
    """Write a Motion as an mjlab/BeyondMimic npz (MuJoCo body order, with name arrays)."""
    motion.validate()
    np.savez(
        path,
        fps=np.array([motion.fps]),
        joint_pos=motion.joint_pos,
        joint_vel=motion.joint_vel,
        body_pos_w=motion.body_pos_w,
        body_quat_w=motion.body_quat_w,
        body_lin_vel_w=motion.body_lin_vel_w,
        body_ang_vel_w=motion.body_ang_vel_w,
        joint_names=np.array(robot.JOINT_NAMES),
        body_names=np.array(robot.BODY_NAMES),
    )


# ---------------------------------------------------------------------------- JSON
def read_json(path: Path, fps: float | None = None) -> RawClip:
    where = str(path)
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise MotionFormatError(f"{where}: not a readable JSON file: {e}") from None
    if not isinstance(data, dict):
        raise MotionFormatError(f"{where}: JSON holds a {type(data).__name__}, want an object")
    _require(where, data, ("joint_pos", "root_pos", "root_quat"))
    return RawClip(
        name=clip_name(path),
        root_pos=_array(where, "root_pos", data["root_pos"], (3,)),
        root_quat=_array(where, "root_quat", data["root_quat"], (4,)),
        joint_pos=_array(where, "joint_pos", data["joint_pos"], (robot.NUM_JOINTS,)),
        fps=float(fps or data.get("fps", 50.0)),
        source=f"JSON clip {path.name}",
        licence=str(data.get("licence", "")),
    )


def write_json(motion: Motion, path: str | Path) -> None:
    """Write the JSON clip format (root from the pelvis body, quaternion wxyz)."""
    root = robot.body_index(robot.ROOT_BODY)
    clip = {
        "fps": motion.fps,
        "root_pos": motion.body_pos_w[:, root].tolist(),
        "root_quat": motion.body_quat_w[:, root].tolist(),
        "joint_pos": motion.joint_pos.tolist(),
    }
    Path(path).write_text(json.dumps(clip))


# ---------------------------------------------------------------------------- cleaning and dispatch
def trim_corrupt_frames(clip: RawClip, cfg: ConvertConfig) -> RawClip:
    """Drop leading/trailing frames whose root jumps faster than ``max_root_speed``; refuse inner jumps."""
    num_frames = clip.root_pos.shape[0]
    jumps = np.linalg.norm(np.diff(clip.root_pos, axis=0), axis=1)
    bound = cfg.max_root_speed / clip.fps
    bad = np.flatnonzero(~(jumps <= bound))  # NaN counts as bad
    dots = np.abs(np.sum(clip.root_quat[1:] * clip.root_quat[:-1], axis=1))
    turn_speed = 2.0 * np.arccos(np.clip(dots, 0.0, 1.0)) * clip.fps  # rad/s between frames
    edge = np.arange(num_frames - 1)
    edge = (edge < cfg.max_edge_frames) | (edge >= num_frames - 1 - cfg.max_edge_frames)
    spins = np.flatnonzero(edge & ~(turn_speed <= cfg.max_edge_root_ang_speed))
    lead = np.union1d(bad[bad < cfg.max_edge_frames], spins[spins < cfg.max_edge_frames])
    trail = np.union1d(
        bad[bad >= num_frames - 1 - cfg.max_edge_frames], spins[spins >= num_frames - 1 - cfg.max_edge_frames]
    )
    start = int(lead.max()) + 1 if lead.size else 0
    end = int(trail.min()) + 1 if trail.size else num_frames
    inner = bad[(bad >= start) & (bad < end - 1)]
    if inner.size or end - start < 2:
        i = int(inner[0]) if inner.size else int(bad[0])
        raise MotionFormatError(
            f"{clip.name}: root jumps {jumps[i]:.3f} m between frames {i} and {i + 1} "
            f"(bound {bound:.3f} m at {clip.fps:g} fps); at most {cfg.max_edge_frames} end frames are trimmed"
        )
    if start == 0 and end == num_frames:
        return clip
    steps = list(clip.preprocessing)
    if start:
        steps.append(
            f"trimmed {start} leading corrupt frame(s) (root jump > {bound:.2f} m/frame "
            f"or turn > {cfg.max_edge_root_ang_speed:g} rad/s)"
        )
    if end < num_frames:
        steps.append(
            f"trimmed {num_frames - end} trailing corrupt frame(s) (root jump > {bound:.2f} m/frame "
            f"or turn > {cfg.max_edge_root_ang_speed:g} rad/s)"
        )
    sl = slice(start, end)
    return RawClip(
        clip.name,
        clip.root_pos[sl],
        clip.root_quat[sl],
        clip.joint_pos[sl],
        clip.fps,
        clip.source,
        clip.licence,
        steps,
    )


def detect_format(path: Path) -> str:
    name = path.name.lower()
    for suffixes, fmt in (
        ((".csv", ".csv.gz"), "lafan_csv"),
        ((".pkl",), "pkl"),
        ((".npz",), "npz"),
        ((".json",), "json"),
    ):
        if name.endswith(suffixes):
            return fmt
    raise MotionFormatError(f"{path}: can't tell the format from the suffix; pass --format")


def read_clip(path: str | Path, fmt: str = "auto", fps_origin: float | None = None) -> RawClip:
    path = Path(path)
    if fmt not in FORMATS:
        raise ValueError(f"unknown format {fmt!r}, choose from {FORMATS}")
    fmt = detect_format(path) if fmt == "auto" else fmt
    if fmt == "lafan_csv":
        return read_lafan_csv(path, fps_origin or 30.0)
    reader = {"pkl": read_pkl, "npz": read_npz, "json": read_json}[fmt]
    return reader(path, fps_origin)


def convert_file(
    path: str | Path,
    fmt: str = "auto",
    *,
    fps_origin: float | None = None,
    max_seconds: float | None = None,
    cfg: ConvertConfig | None = None,
) -> Motion:
    """Read any supported format, trim corrupt end frames, optionally cut, and annotate."""
    cfg = cfg or ConvertConfig()
    clip = trim_corrupt_frames(read_clip(path, fmt, fps_origin), cfg)
    if max_seconds is not None:
        keep = int(np.floor(max_seconds * clip.fps)) + 1
        if keep < clip.root_pos.shape[0]:
            clip.root_pos, clip.root_quat, clip.joint_pos = (
                a[:keep] for a in (clip.root_pos, clip.root_quat, clip.joint_pos)
            )
            clip.preprocessing = clip.preprocessing + [f"cut to the first {max_seconds:g} s"]
    return annotate(
        clip.root_pos,
        clip.root_quat,
        clip.joint_pos,
        clip.fps,
        name=clip.name,
        source=clip.source,
        licence=clip.licence,
        preprocessing=clip.preprocessing,
        contact_cfg=cfg.contact,
    )
