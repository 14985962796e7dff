"""Readers for external motion formats -> annotated Motion (root + joints, then ``annotate``).

Formats: G1 CSVs (.csv/.csv.gz: root xyz + root quaternion + 29 joints; Unitree's LAFAN1-G1 at
30 fps xyzw, G1 Moves at 60 fps xyzw, ProtoMotions' text-to-motion clips at 30 fps wxyz),
TWIST2/GMT/GMR pickles and ASAP joblib dumps (restricted unpicklers: numpy arrays and builtins
only), mjlab/BeyondMimic npz (root re-derived from the pelvis body, everything else re-annotated)
and JSON clips (humanoid-policy-viewer style, root quaternion wxyz). ``SOURCES`` names the
settings of each public source (``--source g1moves``). Quaternions leave here as wxyz.
"""

from __future__ import annotations

import gzip
import io
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fast_warp import robot
from fast_warp.motions.annotate import ContactConfig, annotate
from fast_warp.motions.format import Motion, MotionFormatError
from fast_warp.motions.safe_pickle import UnsafePickleError, safe_load

FORMATS = ("auto", "lafan_csv", "pkl", "npz", "json")
QUAT_ORDERS = ("xyzw", "wxyz")
LAFAN_LICENCE = "CC BY-NC-ND 4.0 (LAFAN1, Ubisoft La Forge); Unitree retarget"
TWIST2_LICENCE = "MIT (amazon-far/TWIST2)"
G1MOVES_LICENCE = (
    'CC BY 4.0: "G1 Moves" by Experiential Technologies (performers Mitch Chaiet, Jasmine Coro, '
    "Mike Gassaway; MOVIN TRACIN mocap, movin_sdk_python retarget)"
)
ASAP_LICENCE = "MIT (LeCAR-Lab/ASAP)"
KIMODO_LICENCE = "Apache-2.0 (NVlabs/ProtoMotions, text-to-motion output)"
LFS_POINTER = b"version https://git-lfs.github.com/spec/"


@dataclass(frozen=True)
class Source:
    """How one public motion source is stored: format, frame rate, root quaternion order, licence."""

    format: str
    fps: float | None  # None: read from the file
    quat_order: str
    licence: str
    label: str


SOURCES: dict[str, Source] = {
    "g1moves": Source("lafan_csv", 60.0, "xyzw", G1MOVES_LICENCE, "G1 Moves mocap CSV"),
    "lafan": Source("lafan_csv", 30.0, "xyzw", LAFAN_LICENCE, "Unitree LAFAN1-G1 retarget CSV"),
    "kimodo": Source("lafan_csv", 30.0, "wxyz", KIMODO_LICENCE, "ProtoMotions text-to-motion CSV"),
    "asap": Source("pkl", None, "xyzw", ASAP_LICENCE, "ASAP video-derived joblib pickle"),
    "twist2": Source("pkl", None, "xyzw", TWIST2_LICENCE, "TWIST2 pickle"),
}

# GMT's 23-DoF order: 12 leg, 3 waist, 4 per arm (shoulder pitch/roll/yaw, elbow); no wrists.
GMT_23_JOINTS: tuple[str, ...] = robot.JOINT_NAMES[:19] + robot.JOINT_NAMES[22:26]


@dataclass
class ConvertConfig:
    """Limits and checks of the clip converter (frame counts, fps, quaternion sanity, corrupt-frame trims)."""

    max_frames: int = 360_000  # input and 50 fps output frames per clip (2 h at 50 fps): a memory cap
    min_fps: float = 1.0  # frame rates outside [min_fps, max_fps] are refused
    max_fps: float = 1000.0
    quat_norm_tol: float = 1e-2  # |‖q‖ − 1| above this: wrong columns or quaternion order, refused
    max_tilted_share: float = 0.5  # share of frames with the pelvis tilted > 60°: wrong quaternion order
    floor_warn_depth: float = 0.02  # m; warn when the reference feet sit deeper below the floor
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
    """Reorder quaternions (..., 4) from xyzw to wxyz (float64)."""
    return np.roll(np.asarray(q, dtype=np.float64), 1, axis=-1)


def to_wxyz(q: np.ndarray, order: str) -> np.ndarray:
    """Quaternions (..., 4) in ``order`` ("wxyz" or "xyzw") as wxyz float64; ValueError for another order."""
    if order not in QUAT_ORDERS:
        raise ValueError(f"unknown quaternion order {order!r}, choose from {QUAT_ORDERS}")
    return xyzw_to_wxyz(q) if order == "xyzw" else np.asarray(q, dtype=np.float64)


def check_root_quaternions(
    where: str, quat_wxyz: np.ndarray, order: str, cfg: ConvertConfig, require_unit: bool = True
) -> None:
    """Refuse root quaternions that are not unit (``require_unit``: CSVs; GMT's pickles store scaled
    ones, which are normalised), or that put the pelvis on its side or upside down in most frames:
    both mean wrong columns or the wrong declared component order."""
    norm = np.linalg.norm(quat_wxyz, axis=1)
    bad = np.flatnonzero(~(np.abs(norm - 1.0) <= cfg.quat_norm_tol) if require_unit else ~(norm > 1e-6))
    if bad.size:
        raise MotionFormatError(
            f"{where}: root quaternion is not unit at frame {bad[0]} (norm {norm[bad[0]]:.4g}); "
            "check the column layout"
        )
    x, y = quat_wxyz[:, 1] / norm, quat_wxyz[:, 2] / norm
    up = 1.0 - 2.0 * (x**2 + y**2)  # world z of the pelvis z axis
    tilted = float(np.mean(up < 0.5))
    if tilted > cfg.max_tilted_share:
        other = QUAT_ORDERS[1 - QUAT_ORDERS.index(order)]
        raise MotionFormatError(
            f"{where}: read as {order}, the pelvis is tilted more than 60 degrees in {100 * tilted:.0f} % "
            f"of frames: the root quaternion order looks wrong (try --quat-order {other})"
        )


def check_fps(where: str, fps, cfg: ConvertConfig) -> float:
    """The clip's frame rate as a float; MotionFormatError (naming ``where``) outside the configured range."""
    try:
        value = float(np.asarray(fps).reshape(-1)[0])
    except (TypeError, ValueError, IndexError):
        raise MotionFormatError(f"{where}: fps {fps!r} is not a number") from None
    if not cfg.min_fps <= value <= cfg.max_fps:  # NaN fails too
        raise MotionFormatError(f"{where}: fps {value!r} is outside [{cfg.min_fps:g}, {cfg.max_fps:g}]")
    return value


def check_frame_count(where: str, num_frames: int, fps: float, cfg: ConvertConfig) -> None:
    """Before anything is allocated: at least 2 frames, at most ``max_frames`` in and out (50 fps)."""
    if num_frames < 2:
        raise MotionFormatError(f"{where}: {num_frames} frame(s), a clip needs at least 2")
    out = int((num_frames - 1) / fps * 50.0) + 1
    if max(num_frames, out) > cfg.max_frames:
        raise MotionFormatError(
            f"{where}: {num_frames} frames at {fps:g} fps ({out} at 50 fps) exceed the cap of "
            f"{cfg.max_frames} (ConvertConfig.max_frames)"
        )


def read_bytes(path: Path) -> bytes:
    """File content, gunzipped for .gz; a Git LFS pointer (clips fetched without ``git lfs pull``) is
    named as such."""
    try:
        raw = path.read_bytes()
        if raw[:2] == b"\x1f\x8b":
            raw = gzip.decompress(raw)
    except (OSError, EOFError, gzip.BadGzipFile) as e:
        raise MotionFormatError(f"{path}: cannot read: {type(e).__name__}: {e}") from None
    if raw.startswith(LFS_POINTER):
        raise MotionFormatError(
            f"{path}: this is a Git LFS pointer, not the clip itself; fetch the data with `git lfs pull`"
        )
    return raw


def clip_name(path: Path) -> str:
    """Clip name of ``path``: its file name without the known clip suffixes."""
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


# ---------------------------------------------------------------------------- G1 CSV
def read_lafan_csv(
    path: Path, fps: float = 30.0, quat_order: str = "xyzw", source: Source | None = None
) -> RawClip:
    """A headerless 36-column G1 CSV: root xyz, root quaternion in ``quat_order``, 29 joints."""
    text = read_bytes(path)
    try:
        data = np.loadtxt(io.BytesIO(text), delimiter=",", ndmin=2)
    except ValueError as e:
        raise MotionFormatError(f"{path}: not a numeric CSV: {e}") from None
    if data.shape[1] != 7 + robot.NUM_JOINTS:
        raise MotionFormatError(
            f"{path}: {data.shape[1]} columns, a G1 CSV has 36 (root xyz, root quaternion, 29 joints)"
        )
    source = source or SOURCES["lafan"]
    return RawClip(
        name=clip_name(path),
        root_pos=data[:, :3],
        root_quat=to_wxyz(data[:, 3:7], quat_order),
        joint_pos=data[:, 7:],
        fps=fps,
        source=f"{source.label} {path.name}",
        licence=source.licence,
    )


# ---------------------------------------------------------------------------- pickles
def safe_pickle_load(path: Path):
    """Unpickle ``path`` with the allow-list unpickler; a refusal becomes a MotionFormatError."""
    raw = read_bytes(path)
    try:
        return safe_load(path, raw)
    except UnsafePickleError as e:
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
        return joints, ["23-DoF joints (GMT/ASAP order) mapped by name; wrists held at the default pose"]
    raise MotionFormatError(
        f"{where}: field 'dof_pos' has {dof_pos.shape[1]} columns, want 29 or 23 (GMT/ASAP)"
    )


# ASAP/PHC field names -> ours; ASAP files hold {clip_name: {fields}}.
_PHC_FIELDS = {"root_trans_offset": "root_pos", "dof": "dof_pos"}


def _unwrap_phc(where: str, data: dict) -> tuple[dict, bool]:
    if len(data) == 1:
        inner = next(iter(data.values()))
        if isinstance(inner, dict) and ("dof" in inner or "root_trans_offset" in inner):
            return {_PHC_FIELDS.get(k, k): v for k, v in inner.items()}, True
    return data, False


def read_pkl(
    path: Path, fps: float | None = None, quat_order: str = "xyzw", cfg: ConvertConfig | None = None
) -> RawClip:
    """TWIST2/GMT pickles and ASAP joblib dumps (one clip each), restricted unpickling."""
    cfg = cfg or ConvertConfig()
    data = safe_pickle_load(path)
    where = str(path)
    if not isinstance(data, dict):
        raise MotionFormatError(f"{where}: pickle holds a {type(data).__name__}, want a dict")
    data, asap = _unwrap_phc(where, data)
    _require(where, data, ("root_pos", "root_rot", "dof_pos") + (() if fps else ("fps",)))
    fps = check_fps(where, fps or data["fps"], cfg)
    root_pos = _array(where, "root_pos", data["root_pos"], (3,))
    check_frame_count(where, root_pos.shape[0], fps, cfg)
    root_rot = _array(where, "root_rot", data["root_rot"], (4,))
    joints, steps = _map_dof(where, _array(where, "dof_pos", data["dof_pos"]))
    if not root_rot.shape[0] == joints.shape[0] == root_pos.shape[0]:
        raise MotionFormatError(
            f"{where}: root_pos has {root_pos.shape[0]} frames, root_rot {root_rot.shape[0]}, "
            f"dof_pos {joints.shape[0]}"
        )
    twist2_layout = joints.shape[1] == robot.NUM_JOINTS and not steps
    kind, licence = ("TWIST2", TWIST2_LICENCE) if twist2_layout else ("GMT", "")
    if asap:
        kind, licence = "ASAP", ASAP_LICENCE
    return RawClip(
        name=clip_name(path),
        root_pos=root_pos,
        root_quat=to_wxyz(root_rot, quat_order),
        joint_pos=joints,
        fps=fps,
        source=f"{kind} pickle {path.name}",
        licence=licence,
        preprocessing=steps,
    )


# ---------------------------------------------------------------------------- mjlab npz
def _name_list(data, key: str) -> list[str] | None:
    return [str(n) for n in data[key].reshape(-1)] if key in data else None


def read_npz(path: Path, fps: float | None = None, cfg: ConvertConfig | None = None) -> RawClip:
    """mjlab/BeyondMimic npz: root from the pelvis body; joints remapped by ``joint_names`` if present."""
    where = str(path)
    try:
        data = dict(np.load(path, allow_pickle=False))
    except (OSError, ValueError) as e:
        raise MotionFormatError(f"{where}: not a readable npz (pickled objects are refused): {e}") from None
    if "meta" in data:  # our own format: names live in the JSON meta
        try:
            meta = json.loads(str(data["meta"]))
            data["body_names"], data["joint_names"] = (
                np.array(meta["body_names"]),
                np.array(meta["joint_names"]),
            )
            fps = fps or meta["fps"]
        except (ValueError, TypeError, KeyError) as e:
            raise MotionFormatError(f"{where}: malformed 'meta' ({type(e).__name__}: {e})") from None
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
    cfg = cfg or ConvertConfig()
    fps = check_fps(where, fps or data["fps"], cfg)
    check_frame_count(where, joint_pos.shape[0], fps, cfg)
    if joint_pos.shape[0] != body_pos.shape[0]:
        raise MotionFormatError(
            f"{where}: joint_pos has {joint_pos.shape[0]} frames, body_pos_w {body_pos.shape[0]}"
        )
    return RawClip(
        name=clip_name(path),
        root_pos=body_pos[:, root],
        root_quat=body_quat[:, root],
        joint_pos=joint_pos,
        fps=fps,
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
def read_json(path: Path, fps: float | None = None, cfg: ConvertConfig | None = None) -> RawClip:
    """Read a JSON clip (root pose, joint angles, fps) into a ``RawClip``; ``fps`` overrides the file's."""
    where = str(path)
    try:
        data = json.loads(read_bytes(path))
    except ValueError as e:
        raise MotionFormatError(f"{where}: not a readable JSON file: {e}") from None
    if not isinstance(data, dict):
        raise MotionFormatError(f"{where}: JSON holds a {type(data).__name__}, want an object")
    _require(where, data, ("joint_pos", "root_pos", "root_quat"))
    cfg = cfg or ConvertConfig()
    fps = check_fps(where, fps or data.get("fps", 50.0), cfg)
    lengths = {
        k: len(data[k]) if isinstance(data[k], list) else -1 for k in ("root_pos", "root_quat", "joint_pos")
    }
    if len(set(lengths.values())) != 1 or -1 in lengths.values():
        raise MotionFormatError(
            f"{where}: root_pos, root_quat and joint_pos must be lists of one length, got {lengths}"
        )
    check_frame_count(where, lengths["root_pos"], fps, cfg)
    return RawClip(
        name=clip_name(path),
        root_pos=_array(where, "root_pos", data["root_pos"], (3,)),
        root_quat=_array(where, "root_quat", data["root_quat"], (4,)),
        joint_pos=_array(where, "joint_pos", data["joint_pos"], (robot.NUM_JOINTS,)),
        fps=fps,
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
    # Turn rate between unit quaternions: un-normalised ones (stored with 5-6 digits) overstate the
    # dot product's deviation from 1 and would read as spins.
    unit = clip.root_quat / np.maximum(np.linalg.norm(clip.root_quat, axis=1, keepdims=True), 1e-12)
    dots = np.abs(np.sum(unit[1:] * unit[:-1], axis=1))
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
    """Input format ("lafan_csv", "pkl", "npz" or "json") from the file suffix of ``path``."""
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


def read_clip(
    path: str | Path,
    fmt: str = "auto",
    fps_origin: float | None = None,
    *,
    source: str | None = None,
    quat_order: str | None = None,
    cfg: ConvertConfig | None = None,
) -> RawClip:
    """Read one clip. ``source`` (a ``SOURCES`` key) sets format, fps, quaternion order and licence;
    ``fmt``, ``fps_origin`` and ``quat_order`` override it."""
    path = Path(path)
    cfg = cfg or ConvertConfig()
    if fmt not in FORMATS:
        raise ValueError(f"unknown format {fmt!r}, choose from {FORMATS}")
    if source is not None and source not in SOURCES:
        raise ValueError(f"unknown source {source!r}, choose from {tuple(SOURCES)}")
    if quat_order is not None and quat_order not in QUAT_ORDERS:
        raise ValueError(f"unknown quaternion order {quat_order!r}, choose from {QUAT_ORDERS}")
    preset = SOURCES.get(source) if source else None
    if fmt == "auto":
        fmt = preset.format if preset else detect_format(path)
    fps = fps_origin or (preset.fps if preset else None)
    order = quat_order or (preset.quat_order if preset else "xyzw")
    where = str(path)
    if fmt == "lafan_csv":
        clip = read_lafan_csv(path, check_fps(where, fps or 30.0, cfg), order, preset)
        check_frame_count(where, clip.root_pos.shape[0], clip.fps, cfg)
    elif fmt == "pkl":
        clip = read_pkl(path, fps, order, cfg)
    elif fmt == "npz":
        clip = read_npz(path, fps, cfg)
    else:
        clip = read_json(path, fps, cfg)
    if fmt in ("lafan_csv", "pkl"):  # the two formats whose files do not name their quaternion order
        check_root_quaternions(where, clip.root_quat, order, cfg, require_unit=fmt == "lafan_csv")
    if preset is not None:
        clip.licence = preset.licence
    return clip


def convert_file(
    path: str | Path,
    fmt: str = "auto",
    *,
    fps_origin: float | None = None,
    max_seconds: float | None = None,
    source: str | None = None,
    quat_order: str | None = None,
    cfg: ConvertConfig | None = None,
) -> Motion:
    """Read any supported format, trim corrupt end frames, optionally cut, and annotate."""
    cfg = cfg or ConvertConfig()
    raw = read_clip(path, fmt, fps_origin, source=source, quat_order=quat_order, cfg=cfg)
    try:
        clip = trim_corrupt_frames(raw, cfg)
    except MotionFormatError as e:
        raise MotionFormatError(f"{path}: {e}") from None
    if max_seconds is not None:
        if not max_seconds > 0:
            raise MotionFormatError(f"max_seconds must be positive, got {max_seconds!r}")
        keep = int(np.floor(max_seconds * clip.fps)) + 1
        if keep < clip.root_pos.shape[0]:
            clip.root_pos, clip.root_quat, clip.joint_pos = (
                a[:keep] for a in (clip.root_pos, clip.root_quat, clip.joint_pos)
            )
            clip.preprocessing = clip.preprocessing + [f"cut to the first {max_seconds:g} s"]
    try:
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
            floor_warn_depth=cfg.floor_warn_depth,
        )
    except MotionFormatError as e:
        raise MotionFormatError(f"{path}: {e}") from None
