"""Shared helpers for the motion data tests: small synthetic clips and the external data folder."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fast_warp import robot
from fast_warp.motions.annotate import annotate
from fast_warp.motions.format import Motion

EXTERNAL = Path(__file__).resolve().parents[2].parent / "shared" / "external"  # ../shared from the root


def external(relative: str) -> Path:
    path = EXTERNAL / relative
    if not path.exists():
        pytest.skip(f"external reference file {path} not present (needs ../shared/external)")
    return path


SHARED_MOTIONS = EXTERNAL.parent / "motions"


def shared_motions(relative: str = "") -> Path:
    path = SHARED_MOTIONS / relative
    if not path.exists():
        pytest.skip(f"real motion data {path} not present (needs ../shared/motions)")
    return path


def write_g1_csv(path: Path, root_pos, root_quat_wxyz, joints, order: str = "xyzw", gz: bool = False) -> Path:
    """A headerless 36-column G1 CSV (root xyz, root quaternion in ``order``, 29 joints)."""
    import gzip

    quat = np.roll(root_quat_wxyz, -1, axis=1) if order == "xyzw" else root_quat_wxyz
    text = "\n".join(",".join(f"{v:.6f}" for v in row) for row in np.hstack([root_pos, quat, joints]))
    path.write_bytes(gzip.compress(text.encode()) if gz else text.encode())
    return path


def walking_clip(num_frames: int = 60, fps: float = 50.0, seed: int = 0) -> tuple[np.ndarray, ...]:
    """(root_pos, root_quat wxyz, joint_pos): default pose swaying gently, moving forward and turning."""
    t = np.arange(num_frames) / fps
    rng = np.random.default_rng(seed)
    root_pos = np.stack(
        [0.3 * t, 0.02 * np.sin(2 * np.pi * t), np.full_like(t, robot.DEFAULT_ROOT_HEIGHT)], 1
    )
    yaw = 0.4 * t
    root_quat = np.stack([np.cos(yaw / 2), 0 * t, 0 * t, np.sin(yaw / 2)], 1)
    phase = rng.uniform(0, 2 * np.pi, robot.NUM_JOINTS)
    joint_pos = robot.DEFAULT_JOINT_POS + 0.05 * np.sin(2 * np.pi * t[:, None] + phase)
    return root_pos, root_quat, joint_pos


@pytest.fixture(scope="session")
def walk_motion() -> Motion:
    return annotate(*walking_clip(), 50.0, name="walk", source="test", licence="CC0")
