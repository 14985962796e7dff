"""Whole-body inverse kinematics for procedural clips: planted feet, CoM over support.

Per frame, the pelvis orientation and height, the waist and the arms are given; the solver
moves the pelvis horizontally and the 12 leg joints by damped least squares on MuJoCo
Jacobians with two priorities: first, planted feet reach their (flat) target poses and the
whole-body CoM ground projection reaches its target; then, in the null space of those,
swinging feet follow their arcs and lifted legs blend toward given joint postures. Frames
are solved in order, each warm started from the previous one, so the solution is continuous.

Also holds the wxyz quaternion helpers the generator needs beyond those in annotate.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from fast_warp import robot
from fast_warp.npquat import quat_conj, quat_mul, quat_to_rotvec
from fast_warp.sim.scene import build_model

LEG_JOINTS = 12  # left then right: hip pitch, roll, yaw, knee, ankle pitch, ankle roll
FOOT_BODY_IDS = tuple(robot.body_index(b) + 1 for b in robot.FEET_BODIES)  # MuJoCo ids
# Optimised velocity DoFs: pelvis x, y (free joint) and the leg joints.
_DOFS = np.r_[0, 1, 6 : 6 + LEG_JOINTS]


# ---- the solver ----
@dataclass
class IKConfig:
    """Whole-body IK solver settings: iterations, step limits, damping and task weights."""

    iterations: int = 25
    tolerance: float = 1e-7  # stop when the step is this small (m / rad)
    max_step: float = 0.1  # m / rad per iteration
    damping: float = 1e-6  # Levenberg damping, relative to the system's scale
    foot_rot_scale: float = 0.2  # m per rad: weights foot orientation against position
    posture_weight: float = 0.1  # 1 rad of posture error costs like 0.1 m of a weight-10 foot task
    limit_fraction: float = 0.95  # legs are clamped to this fraction of the joint range


@dataclass
class IKTargets:
    """Per-frame targets for T frames (world frame, wxyz)."""

    root_z: np.ndarray  # (T,)
    root_quat: np.ndarray  # (T,4)
    upper_joints: np.ndarray  # (T,17) waist + arms, robot order after the legs
    foot_pos: np.ndarray  # (T,2,3) ankle-roll link origins
    foot_quat: np.ndarray  # (T,2,4)
    foot_weight: np.ndarray  # (T,2) weight of each foot-pose task that is not planted
    foot_planted: np.ndarray  # (T,2) bool: planted feet are a hard (first-priority) task
    leg_posture: np.ndarray  # (T,2,6) joint targets for legs in posture mode
    posture_weight: np.ndarray  # (T,2) 0: foot task only, 1: posture only
    com_xy: np.ndarray  # (T,2) target of the CoM ground projection
    root_xy_guess: np.ndarray  # (2,) pelvis start position for the first frame

    def __post_init__(self) -> None:
        t = self.root_z.shape[0]
        shapes = {
            "root_quat": (t, 4),
            "upper_joints": (t, robot.NUM_JOINTS - LEG_JOINTS),
            "foot_pos": (t, 2, 3),
            "foot_quat": (t, 2, 4),
            "foot_weight": (t, 2),
            "foot_planted": (t, 2),
            "leg_posture": (t, 2, 6),
            "posture_weight": (t, 2),
            "com_xy": (t, 2),
            "root_xy_guess": (2,),
        }
        for name, shape in shapes.items():
            got = np.shape(getattr(self, name))
            if got != shape:
                raise ValueError(f"IKTargets.{name} has shape {got}, expected {shape}")


@dataclass
class IKResult:
    """Solved root pose and joints per frame, with the residual foot and CoM errors."""

    root_pos: np.ndarray  # (T,3)
    root_quat: np.ndarray  # (T,4)
    joint_pos: np.ndarray  # (T,29)
    foot_pos_error: np.ndarray  # (T,2) m, after solving
    foot_rot_error: np.ndarray  # (T,2) rad
    com_error: np.ndarray  # (T,) m, horizontal


class WholeBodyIK:
    """Per-frame Gauss-Newton IK on the G1 MuJoCo model: planted feet and CoM targets first, then
    posture, with the legs clamped inside their joint ranges.
    """

    def __init__(self, cfg: IKConfig | None = None, model: mujoco.MjModel | None = None):
        self.cfg = cfg or IKConfig()
        self.model = model if model is not None else build_model()
        self.data = mujoco.MjData(self.model)
        lo, hi = self.model.jnt_range[1 : 1 + LEG_JOINTS].T
        mid, half = (lo + hi) / 2, (hi - lo) / 2 * self.cfg.limit_fraction
        self.leg_lo, self.leg_hi = mid - half, mid + half
        nv = self.model.nv
        self._jacp, self._jacr, self._jcom = np.zeros((3, nv)), np.zeros((3, nv)), np.zeros((3, nv))

    def _forward(self) -> None:
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_comPos(self.model, self.data)

    def _foot_residual(self, k: int, pos: np.ndarray, quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(6,) error [position; scaled rotation vector] and its (6, n) Jacobian."""
        d, bid, s = self.data, FOOT_BODY_IDS[k], self.cfg.foot_rot_scale
        mujoco.mj_jacBody(self.model, d, self._jacp, self._jacr, bid)
        err_p = pos - d.xpos[bid]
        err_r = quat_to_rotvec(quat_mul(quat, quat_conj(d.xquat[bid])))
        jac = np.vstack([self._jacp[:, _DOFS], s * self._jacr[:, _DOFS]])
        return np.r_[err_p, s * err_r], jac

    def _step(self, t: int, qpos: np.ndarray, targets: IKTargets) -> np.ndarray:
        """One Gauss-Newton step, two priorities: planted feet and the CoM first, then, in their
        null space, swinging feet and legs blending between foot pose and posture (weighted)."""
        cfg, d, n = self.cfg, self.data, len(_DOFS)
        hard_e, hard_j, soft_e, soft_j, soft_w = [], [], [], [], []
        for k in range(2):
            w_post, w_foot = targets.posture_weight[t, k], targets.foot_weight[t, k]
            planted = bool(targets.foot_planted[t, k]) and w_post == 0
            if planted or w_foot > 0:
                e, j = self._foot_residual(k, targets.foot_pos[t, k], targets.foot_quat[t, k])
                if planted:
                    hard_e.append(e), hard_j.append(j)
                else:
                    soft_e.append(e), soft_j.append(j), soft_w.append(np.full(6, w_foot * (1 - w_post)))
            if w_post > 0:
                j = np.zeros((6, n))
                j[:, 2 + 6 * k : 8 + 6 * k] = np.eye(6)
                soft_e.append(targets.leg_posture[t, k] - qpos[7 + 6 * k : 13 + 6 * k]), soft_j.append(j)
                soft_w.append(np.full(6, cfg.posture_weight * w_post))
        mujoco.mj_jacSubtreeCom(self.model, d, self._jcom, 1)
        hard_e.append(targets.com_xy[t] - d.subtree_com[1, :2])
        hard_j.append(self._jcom[:2, _DOFS])

        e1, j1 = np.concatenate(hard_e), np.vstack(hard_j)
        gram = j1 @ j1.T
        gram[np.diag_indices(len(e1))] += cfg.damping * (1.0 + np.trace(gram) / len(e1))
        pinv = j1.T @ np.linalg.inv(gram)
        step, null = pinv @ e1, np.eye(n) - pinv @ j1
        if not soft_e:
            return step
        e2, j2, w2 = np.concatenate(soft_e), np.vstack(soft_j) @ null, np.concatenate(soft_w)
        jw = j2.T * w2
        lhs = jw @ j2
        lhs[np.diag_indices(n)] += cfg.damping * (1.0 + np.trace(lhs) / n)
        rhs = jw @ (e2 - np.vstack(soft_j) @ step)
        return step + null @ np.linalg.solve(lhs, rhs)

    def solve(self, targets: IKTargets) -> IKResult:
        """Solve every frame of ``targets`` in order (each warm-started from the previous frame)."""
        cfg, d = self.cfg, self.data
        num = targets.root_z.shape[0]
        qpos = np.zeros(self.model.nq)
        qpos[:2] = targets.root_xy_guess
        qpos[7:] = robot.DEFAULT_JOINT_POS
        out_root, out_joint = np.zeros((num, 3)), np.zeros((num, robot.NUM_JOINTS))
        foot_pos_err, foot_rot_err, com_err = np.zeros((num, 2)), np.zeros((num, 2)), np.zeros(num)
        for t in range(num):
            qpos[2] = targets.root_z[t]
            qpos[3:7] = targets.root_quat[t]
            qpos[7 + LEG_JOINTS :] = targets.upper_joints[t]
            for _ in range(cfg.iterations):
                d.qpos[:] = qpos
                self._forward()
                step = self._step(t, qpos, targets)
                step *= min(
                    1.0, cfg.max_step / max(np.max(np.abs(step)), 1e-12)
                )  # no jumps near singularities
                qpos[:2] += step[:2]
                legs = qpos[7 : 7 + LEG_JOINTS] + step[2:]
                qpos[7 : 7 + LEG_JOINTS] = np.clip(legs, self.leg_lo, self.leg_hi)
                if np.max(np.abs(step)) < cfg.tolerance:
                    break
            d.qpos[:] = qpos
            self._forward()
            for k in range(2):
                bid = FOOT_BODY_IDS[k]
                foot_pos_err[t, k] = np.linalg.norm(targets.foot_pos[t, k] - d.xpos[bid])
                rel = quat_mul(targets.foot_quat[t, k], quat_conj(d.xquat[bid]))
                foot_rot_err[t, k] = np.linalg.norm(quat_to_rotvec(rel))
            com_err[t] = np.linalg.norm(targets.com_xy[t] - d.subtree_com[1, :2])
            out_root[t], out_joint[t] = qpos[:3], qpos[7:]
        return IKResult(out_root, targets.root_quat.copy(), out_joint, foot_pos_err, foot_rot_err, com_err)

    def foot_pose_at(self, root_pos: np.ndarray, root_quat: np.ndarray, joint_pos: np.ndarray) -> np.ndarray:
        """(2,7) [pos, wxyz] of both ankle-roll links for one configuration."""
        self.data.qpos[:3], self.data.qpos[3:7], self.data.qpos[7:] = root_pos, root_quat, joint_pos
        mujoco.mj_kinematics(self.model, self.data)
        return np.array([np.r_[self.data.xpos[b], self.data.xquat[b]] for b in FOOT_BODY_IDS])
