"""Shared fixtures for kernel tests: a seeded RNG (seed printed on failure) and a tiny real sim."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

wp.config.quiet = True


@pytest.fixture
def rng(request) -> np.random.Generator:
    """Fresh random generator; its seed is attached to the test report for reproduction."""
    seed = int(np.random.SeedSequence().entropy % (2**32))
    request.node.user_properties.append(("seed", seed))
    print(f"rng seed = {seed}")  # shown by pytest on failure
    return np.random.default_rng(seed)


@pytest.fixture(scope="session")
def sim4():
    """A real 4-world G1 BatchedSim on Warp's CPU device, at the default standing pose."""
    from fast_warp.sim.batched import BatchedSim, SimConfig

    return BatchedSim(SimConfig(num_worlds=4, device="cpu"))


def random_quats(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 4) uniformly random unit quaternions (wxyz)."""
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


# ----------------------------------------------------------------- float64 NumPy quaternion maths (wxyz)
def np_quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def np_quat_conj(q: np.ndarray) -> np.ndarray:
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def np_quat_to_matrix(q: np.ndarray) -> np.ndarray:
    w, x, y, z = np.moveaxis(q, -1, 0)
    r = np.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    )  # fmt: skip
    return r.reshape(q.shape[:-1] + (3, 3))


def np_quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.einsum("...ij,...j->...i", np_quat_to_matrix(q), v)


def np_quat_rotate_inv(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.einsum("...ji,...j->...i", np_quat_to_matrix(q), v)


def np_rotvec_from_matrix(r: np.ndarray) -> np.ndarray:
    """Rotation vector of rotation matrices (..., 3, 3) via the axis/angle formula (angle < π)."""
    cos = np.clip((np.trace(r, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.arccos(cos)
    axis = np.stack(
        [r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]], -1
    )
    s = np.sin(angle)
    scale = np.where(s > 1e-9, angle / (2.0 * np.where(s > 1e-9, s, 1.0)), 0.5)
    return axis * scale[..., None]


def np_yaw_quat(q: np.ndarray) -> np.ndarray:
    r = np_quat_to_matrix(q)
    yaw = np.arctan2(r[..., 1, 0], r[..., 0, 0])
    z = np.zeros_like(yaw)
    return np.stack([np.cos(yaw / 2), z, z, np.sin(yaw / 2)], -1)
