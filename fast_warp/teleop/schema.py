"""Wire format of one streamed reference frame (schema version 1), little-endian, fixed header + payload.

    offset size  field
    0      4     magic          b"FWTF"
    4      2     version        uint16, SCHEMA_VERSION
    6      2     num_keypoints  uint16 K (0 = none), at most MAX_KEYPOINTS
    8      4     stream_id      uint32, random per publisher start (a restart is a new stream)
    12     8     seq            uint64, +1 per produced frame (gaps = frames lost on the way)
    20     8     timestamp_ns   int64, publisher CLOCK_MONOTONIC at capture (comparable on one host only)
    28     4·36  pose           float32: root position (3, m, world), root quaternion (4, wxyz, unit),
                                joint positions (29, rad, robot.JOINT_NAMES order)
    172    4·3K  keypoints      float32 (K, 3), m, world (optional, e.g. retargeted end effectors)
    end−4  4     crc32          uint32, zlib.crc32 of everything before it

``decode`` never raises anything but ``SchemaError``, whose ``kind`` names the first check that failed.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass

import numpy as np

from fast_warp import robot

MAGIC = b"FWTF"
SCHEMA_VERSION = 1
MAX_KEYPOINTS = 64
HEADER = struct.Struct("<4sHHIQq")
CRC = struct.Struct("<I")
POSE_FLOATS = 3 + 4 + robot.NUM_JOINTS
QUAT_NORM_TOL = 1e-2  # senders send unit quaternions; float32 rounding is far below this
ERROR_KINDS = ("type", "short", "magic", "version", "length", "checksum", "nonfinite", "quaternion")


class SchemaError(ValueError):
    """A malformed message; ``kind`` is one of ERROR_KINDS."""

    def __init__(self, kind: str, message: str):
        super().__init__(f"{kind}: {message}")
        self.kind = kind


@dataclass(frozen=True)
class Frame:
    """One reference frame. Arrays are float32; seq/timestamp/stream are set by the publisher."""

    root_pos: np.ndarray  # (3,)
    root_quat: np.ndarray  # (4,) wxyz
    joint_pos: np.ndarray  # (29,)
    keypoints: np.ndarray | None = None  # (K, 3)
    seq: int = 0
    timestamp_ns: int = 0
    stream_id: int = 0


def message_size(num_keypoints: int) -> int:
    return HEADER.size + 4 * (POSE_FLOATS + 3 * num_keypoints) + CRC.size


def encode(frame: Frame, version: int = SCHEMA_VERSION) -> bytes:
    """Bytes of ``frame``. Checks shapes only (fault injection encodes NaNs and other versions)."""
    pose = np.concatenate([frame.root_pos, frame.root_quat, frame.joint_pos]).astype("<f4")
    if pose.shape != (POSE_FLOATS,):
        raise ValueError(f"pose must have {POSE_FLOATS} values (3 + 4 + 29), got {pose.shape}")
    kp = np.zeros((0, 3), "<f4") if frame.keypoints is None else np.asarray(frame.keypoints, "<f4")
    if kp.ndim != 2 or kp.shape[1] != 3 or kp.shape[0] > MAX_KEYPOINTS:
        raise ValueError(f"keypoints must be (K <= {MAX_KEYPOINTS}, 3), got {kp.shape}")
    body = (
        HEADER.pack(MAGIC, version, kp.shape[0], frame.stream_id, frame.seq, frame.timestamp_ns)
        + pose.tobytes()
        + kp.tobytes()
    )
    return body + CRC.pack(zlib.crc32(body))


def decode(buf: bytes | bytearray | memoryview) -> Frame:
    """Parse and validate one message; raises SchemaError (never anything else) when malformed."""
    if not isinstance(buf, bytes | bytearray | memoryview):  # bytes(int) would allocate, not fail
        raise SchemaError("type", f"not a bytes-like message ({type(buf).__name__})")
    try:
        data = bytes(buf)
    except (TypeError, ValueError, BufferError) as e:
        raise SchemaError("type", f"unreadable buffer ({e})") from e
    if len(data) < HEADER.size + CRC.size:
        raise SchemaError("short", f"{len(data)} bytes, shorter than header + checksum")
    magic, version, k, stream_id, seq, stamp = HEADER.unpack_from(data)
    if magic != MAGIC:
        raise SchemaError("magic", f"bad magic {magic!r}")
    if version != SCHEMA_VERSION:
        raise SchemaError("version", f"schema version {version}, this reader knows {SCHEMA_VERSION}")
    if k > MAX_KEYPOINTS or len(data) != message_size(k):
        raise SchemaError("length", f"{len(data)} bytes for {k} key points, expected {message_size(k)}")
    (crc,) = CRC.unpack_from(data, len(data) - CRC.size)
    if crc != zlib.crc32(data[: -CRC.size]):
        raise SchemaError("checksum", "crc32 mismatch")
    values = np.frombuffer(data, "<f4", count=POSE_FLOATS + 3 * k, offset=HEADER.size).astype(np.float32)
    if not np.isfinite(values).all():
        raise SchemaError("nonfinite", f"NaN/inf at value {int(np.argmin(np.isfinite(values)))}")
    quat = values[3:7]
    norm = float(np.linalg.norm(quat))
    if abs(norm - 1.0) > QUAT_NORM_TOL:
        raise SchemaError("quaternion", f"root quaternion norm {norm:.4g}, expected 1")
    return Frame(
        root_pos=values[0:3],
        root_quat=quat / norm,
        joint_pos=values[7:POSE_FLOATS],
        keypoints=values[POSE_FLOATS:].reshape(k, 3) if k else None,
        seq=seq,
        timestamp_ns=stamp,
        stream_id=stream_id,
    )
