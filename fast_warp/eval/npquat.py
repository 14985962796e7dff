"""Small float64 NumPy helpers for wxyz quaternions (external-policy observation builders)."""

from __future__ import annotations

import numpy as np

from fast_warp.motions.annotate import quat_conj, quat_mul, quat_to_rotvec

__all__ = ["quat_conj", "quat_mul", "quat_to_rotvec", "quat_to_matrix", "rotate_inv", "roll_pitch"]


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of a unit wxyz quaternion."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def rotate_inv(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """R(q)ᵀ v: a world vector expressed in the frame of q."""
    return quat_to_matrix(q).T @ np.asarray(v, dtype=np.float64)


def roll_pitch(q: np.ndarray) -> np.ndarray:
    """(roll, pitch) of the ZYX (yaw-pitch-roll) Euler decomposition of a wxyz quaternion."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    return np.array([roll, pitch])
