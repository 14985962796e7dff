"""Rollouts with real G1 kinematics (mujoco.mj_kinematics on the shipped MJCF) for exporter tests."""

from __future__ import annotations

import fast_warp.export  # noqa: F401  (first: `import fast_warp` picks MUJOCO_GL before mujoco)

# isort: split
import mujoco
import numpy as np
import pytest

from fast_warp import robot
from fast_warp.export.rollout import Rollout
from fast_warp.export.usd import g1_model


def joint_trajectory(num_worlds: int, num_frames: int, fps: float, phase: float = 0.0) -> np.ndarray:
    """(W, T, 36) qpos: pelvis walking forward with a slow yaw, joints swinging about the default pose."""
    rng = np.random.default_rng(7)
    t = np.arange(num_frames) / fps
    w_phase = rng.uniform(0, 2 * np.pi, (num_worlds, 1, robot.NUM_JOINTS)) + phase
    qpos = np.zeros((num_worlds, num_frames, 7 + robot.NUM_JOINTS))
    qpos[..., 0] = 0.6 * t
    qpos[..., 1] = 0.1 * np.arange(num_worlds)[:, None]
    qpos[..., 2] = robot.DEFAULT_ROOT_HEIGHT + 0.02 * np.sin(4 * t)
    yaw = 0.4 * t + phase
    qpos[..., 3], qpos[..., 6] = np.cos(yaw / 2), np.sin(yaw / 2)
    qpos[..., 7:] = robot.DEFAULT_JOINT_POS + 0.4 * np.sin(2 * np.pi * t[None, :, None] + w_phase)
    return qpos


def kinematics(qpos: np.ndarray) -> dict[str, np.ndarray]:
    """Body poses, CoM, ground CoP and foot contacts of a (W, T, 36) qpos trajectory."""
    model = g1_model()
    data = mujoco.MjData(model)
    W, T = qpos.shape[:2]
    pos, quat, com = np.zeros((W, T, 30, 3)), np.zeros((W, T, 30, 4)), np.zeros((W, T, 3))
    mass = model.body_mass[1:]
    for w in range(W):
        for t in range(T):
            data.qpos[:] = qpos[w, t]
            mujoco.mj_kinematics(model, data)
            pos[w, t], quat[w, t] = data.xpos[1:], data.xquat[1:]
            com[w, t] = mass @ data.xipos[1:] / mass.sum()
    feet = robot.body_indices(robot.FEET_BODIES)
    contact = (pos[:, :, feet, 2] < 0.08).astype(np.float32)
    cop = com.copy()
    cop[..., 2] = 0.0
    return {"body_pos_w": pos, "body_quat_w": quat, "com_w": com, "cop_w": cop, "contact": contact}


def make_rollout(
    num_worlds: int = 2, num_frames: int = 12, fps: float = 50.0, reference: bool = True
) -> Rollout:
    qpos = joint_trajectory(num_worlds, num_frames, fps)
    kin = kinematics(qpos)
    ref = {}
    if reference:
        ref_qpos = joint_trajectory(num_worlds, num_frames, fps, phase=0.5)
        ref_kin = kinematics(ref_qpos)
        ref = {
            "ref_qpos": ref_qpos,
            "ref_body_pos_w": ref_kin["body_pos_w"],
            "ref_body_quat_w": ref_kin["body_quat_w"],
        }
    names = [f"clip_{w}" for w in range(num_worlds)]
    return Rollout(fps=fps, qpos=qpos, names=names, **kin, **ref)


@pytest.fixture(scope="session")
def rollout() -> Rollout:
    return make_rollout()
