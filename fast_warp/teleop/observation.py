"""ACTOR_LAYOUT rows in float64 NumPy for one CPU MuJoCo robot (a port of kernels/observations.py's
``_write_actor_terms``, noise-free; tests/teleop checks it against the Warp kernel column by column)."""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from fast_warp import robot
from fast_warp.kernels.observations import ACTOR_LAYOUT, layout_dim
from fast_warp.npquat import quat_conj, quat_mul, quat_to_matrix
from fast_warp.teleop.reference import KEYPOINTS, RefSample, heading, rot_z

ANCHOR = robot.body_index(robot.ANCHOR_BODY)
ACTOR_DIM = layout_dim(ACTOR_LAYOUT)


@dataclass
class RobotState:
    """What the actor reads of the robot: MuJoCo qpos/qvel and bodies without the world body."""

    qpos: np.ndarray  # (36,)
    qvel: np.ndarray  # (35,): root linear velocity (world, body origin), angular (root frame)
    body_pos: np.ndarray  # (30, 3)
    body_quat: np.ndarray  # (30, 4) wxyz

    @classmethod
    def from_data(cls, d: mujoco.MjData) -> RobotState:
        return cls(d.qpos.copy(), d.qvel.copy(), d.xpos[1:].copy(), d.xquat[1:].copy())


def _heading_rel(q: np.ndarray, p: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """(p − origin) in the heading (yaw-only) frame of q; p may be (..., 3)."""
    return (p - origin) @ rot_z(heading(q))


def _six_d(q: np.ndarray) -> np.ndarray:
    return quat_to_matrix(q)[:, :2].reshape(-1)


def keypoint_diff(s: RobotState, ref_pos: np.ndarray, ref_root_pos: np.ndarray, ref_root_quat) -> np.ndarray:
    """(K, 3): reference minus robot key points, each relative to its root in its heading frame."""
    ref = _heading_rel(ref_root_quat, ref_pos, ref_root_pos)
    rob = _heading_rel(s.body_quat[0], s.body_pos[KEYPOINTS], s.body_pos[0])
    return ref - rob


def actor_observation(
    s: RobotState, ref: RefSample, last_action: np.ndarray, default_joint_pos: np.ndarray
) -> np.ndarray:
    """(ACTOR_DIM,) float32 row in ACTOR_LAYOUT order."""
    r_root = quat_to_matrix(s.body_quat[0])
    q_anchor = s.body_quat[ANCHOR]
    r_ref = quat_to_matrix(ref.body_quat_w[0])
    q_ref_root, p_ref_root = ref.body_quat_w[0], ref.body_pos_w[0]
    parts = [
        r_root.T @ s.qvel[0:3],  # free joint: world linear velocity of the root origin
        s.qvel[3:6],  # free joint: angular velocity already in the root frame
        quat_to_matrix(q_anchor).T @ (ref.body_pos_w[ANCHOR] - s.body_pos[ANCHOR]),
        _six_d(quat_mul(quat_conj(q_anchor), ref.body_quat_w[ANCHOR])),
        r_root.T @ np.array([0.0, 0.0, -1.0]),
        s.qpos[7:] - default_joint_pos,
        s.qvel[6:],
        last_action,
        ref.joint_pos,
        ref.joint_vel,
        keypoint_diff(s, ref.body_pos_w[KEYPOINTS], p_ref_root, q_ref_root).reshape(-1),
        r_ref.T @ ref.body_lin_vel_w[0],
        r_ref.T @ ref.body_ang_vel_w[0],
        _heading_rel(q_ref_root, ref.com_w, p_ref_root),
        _heading_rel(q_ref_root, ref.cop_w, p_ref_root),
    ]
    return np.concatenate(parts).astype(np.float32)
