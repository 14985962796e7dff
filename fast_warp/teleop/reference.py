"""Streamed frames → the per-tick reference the policy tracks (the motion library's fields, one frame).

Each accepted frame is annotated on arrival like ``fast_warp.motions.annotate``: forward kinematics
of the G1 (bodies, CoM, foot points), velocities by finite differences against the stream's
previous frame over their timestamp difference (backward, not central: no look-ahead, so no added
latency), foot contact and CoP with annotate's rules. Samples are kept in the publisher's frame;
an ``Alignment`` (yaw about z + horizontal shift, set when a stream (re)starts) re-roots them under
the robot, which is rigid, so it is applied on the fly. ``ReferenceComposer`` turns the state
machine's state into the commanded sample: the stream, a held pose, or a blend (lerp positions and
joints, slerp the root) towards the stream or the safe stand, with velocities scaled by the blend
weight of the stream (0 for held or standing poses).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import mujoco
import numpy as np

from fast_warp import robot
from fast_warp.motions.annotate import ContactConfig, centre_of_pressure, contact_masks
from fast_warp.npquat import quat_conj, quat_mul, quat_slerp, quat_to_rotvec
from fast_warp.sim.scene import FOOT_GEOM_RE, build_model, geom_ids
from fast_warp.teleop.schema import Frame
from fast_warp.teleop.states import State, StateConfig

KEYPOINTS = robot.body_indices(robot.ACTOR_KEYPOINT_BODIES)
SAFE_ROOT_HEIGHT = robot.DEFAULT_ROOT_HEIGHT


def heading(q: np.ndarray) -> float:
    """Yaw (rad about world z) of a wxyz quaternion, as kernels.quat.quat_yaw."""
    w, x, y, z = q
    return float(np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


def yaw_quat(angle: float) -> np.ndarray:
    return np.array([np.cos(0.5 * angle), 0.0, 0.0, np.sin(0.5 * angle)])


def rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass
class Pose:
    root_pos: np.ndarray  # (3,)
    root_quat: np.ndarray  # (4,) wxyz
    joint_pos: np.ndarray  # (29,)


def blend_pose(a: Pose, b: Pose, w: float) -> Pose:
    return Pose(
        a.root_pos + w * (b.root_pos - a.root_pos),
        quat_slerp(a.root_quat, b.root_quat, np.array(w)),
        a.joint_pos + w * (b.joint_pos - a.joint_pos),
    )


@dataclass
class RefSample:
    """One reference frame with the motion library's field names (float64, world frame, wxyz)."""

    pose: Pose
    joint_pos: np.ndarray  # (29,)
    joint_vel: np.ndarray  # (29,)
    body_pos_w: np.ndarray  # (30, 3)
    body_quat_w: np.ndarray  # (30, 4)
    body_lin_vel_w: np.ndarray  # (30, 3)
    body_ang_vel_w: np.ndarray  # (30, 3)
    com_w: np.ndarray  # (3,)
    cop_w: np.ndarray  # (3,)
    contact: np.ndarray  # (2,) 0/1
    keypoints: np.ndarray  # (4, 3): streamed key points if sent (ACTOR_KEYPOINT_BODIES), else from FK
    foot_points: np.ndarray  # (2, K, 3), for contact of the next frame


class Kinematics:
    """annotate.forward_kinematics for one pose with a persistent MjData (allocating one costs ~0.5 ms)."""

    def __init__(self):
        self.model = build_model()
        self.data = mujoco.MjData(self.model)
        ids = geom_ids(self.model, FOOT_GEOM_RE)
        side = [sorted(i for i in ids if self.model.geom(i).name.startswith(s)) for s in ("left", "right")]
        self.feet = np.array(side, dtype=np.int32).reshape(-1)
        self.mass = self.model.body_mass[1:]
        self.radius = self.model.geom_size[self.feet, 0][:, None]
        self.half = self.model.geom_size[self.feet, 1][:, None]

    def __call__(self, pose: Pose) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """body_pos (30, 3), body_quat (30, 4), com (3,), foot_points (2, K, 3), as annotate."""
        d = self.data
        d.qpos[:3], d.qpos[3:7], d.qpos[7:] = pose.root_pos, pose.root_quat, pose.joint_pos
        mujoco.mj_kinematics(self.model, d)
        com = self.mass @ d.xipos[1:] / self.mass.sum()
        pos, axis = d.geom_xpos[self.feet], d.geom_xmat[self.feet][:, [2, 5, 8]]
        ends = np.stack([pos + self.half * axis, pos - self.half * axis], axis=1)
        ends[..., 2] -= self.radius
        return d.xpos[1:].copy(), d.xquat[1:].copy(), com, ends.reshape(2, -1, 3)


_KINEMATICS: list[Kinematics] = []


def _kinematics() -> Kinematics:
    if not _KINEMATICS:  # one per process (the tracker loop is single-threaded)
        _KINEMATICS.append(Kinematics())
    return _KINEMATICS[0]


def kinematic_sample(pose: Pose, prev: RefSample | None = None, dt: float = 0.0) -> RefSample:
    """Annotate one pose; with ``prev`` (and dt > 0) velocities/contact speed are backward differences."""
    bp, bq, com, feet = _kinematics()(pose)
    cfg = ContactConfig()
    if prev is not None and dt > 0:
        jv = (pose.joint_pos - prev.joint_pos) / dt
        lv = (bp - prev.body_pos_w) / dt
        av = quat_to_rotvec(quat_mul(bq, quat_conj(prev.body_quat_w))) / dt
        contact = contact_masks(np.stack([prev.foot_points, feet]), dt, cfg)[1]
    else:
        jv, lv, av = np.zeros(robot.NUM_JOINTS), np.zeros_like(bp), np.zeros_like(bp)
        contact = contact_masks(np.stack([feet, feet]), 1.0, cfg)[1]  # static: zero foot speed
    cop = centre_of_pressure(feet[None], contact[None], com[None], cfg)[0]
    return RefSample(
        pose,
        pose.joint_pos.copy(),
        jv,
        bp,
        bq,
        lv,
        av,
        com,
        cop,
        contact.astype(np.float64),
        bp[KEYPOINTS],
        feet,
    )


@dataclass
class Alignment:
    """p ↦ R_z(yaw) p + shift (shift z = 0), q ↦ yaw_quat ⊗ q: re-roots a stream under the robot."""

    yaw: float = 0.0
    shift: np.ndarray | None = None

    @classmethod
    def onto(cls, source_root: Pose, robot_pos: np.ndarray, robot_quat: np.ndarray) -> Alignment:
        yaw = heading(robot_quat) - heading(source_root.root_quat)
        shift = robot_pos - rot_z(yaw) @ source_root.root_pos
        shift[2] = 0.0
        return cls(yaw, shift)

    def apply(self, s: RefSample, velocity_weight: float = 1.0) -> RefSample:
        r, q, t = rot_z(self.yaw), yaw_quat(self.yaw), self.shift if self.shift is not None else np.zeros(3)
        pos = lambda p: p @ r.T + t  # noqa: E731
        pose = Pose(pos(s.pose.root_pos), quat_mul(q, s.pose.root_quat), s.pose.joint_pos)
        w = velocity_weight
        return replace(
            s,
            pose=pose,
            joint_vel=w * s.joint_vel,
            body_pos_w=pos(s.body_pos_w),
            body_quat_w=quat_mul(q, s.body_quat_w),
            body_lin_vel_w=w * s.body_lin_vel_w @ r.T,
            body_ang_vel_w=w * s.body_ang_vel_w @ r.T,
            com_w=pos(s.com_w),
            cop_w=pos(s.cop_w),
            keypoints=pos(s.keypoints),
            foot_points=pos(s.foot_points),
        )


class StreamBuffer:
    """Latest annotated frame of the current stream (publisher frame), with its predecessor for velocities."""

    def __init__(self, nominal_dt: float = 0.02):
        self.nominal_dt = nominal_dt
        self.latest: RefSample | None = None
        self.frame: Frame | None = None

    def push(self, frame: Frame, new_stream: bool) -> RefSample:
        pose = Pose(*(np.asarray(a, np.float64) for a in (frame.root_pos, frame.root_quat, frame.joint_pos)))
        prev = None if new_stream or self.frame is None else self.latest
        dt = 0.0
        if prev is not None:  # publisher timestamps; clamp against a bad clock, not against drops
            dt = float(
                np.clip((frame.timestamp_ns - self.frame.timestamp_ns) / 1e9, 0.25 * self.nominal_dt, 1.0)
            )
        sample = kinematic_sample(pose, prev, dt)
        if frame.keypoints is not None and frame.keypoints.shape == sample.keypoints.shape:
            sample.keypoints = frame.keypoints.astype(np.float64)
        self.latest, self.frame = sample, frame
        return sample


def safe_stand_pose(robot_pos: np.ndarray, robot_quat: np.ndarray) -> Pose:
    """The default (knees-bent) stance under the robot, at its heading."""
    return Pose(
        np.array([robot_pos[0], robot_pos[1], SAFE_ROOT_HEIGHT]),
        yaw_quat(heading(robot_quat)),
        robot.DEFAULT_JOINT_POS.copy(),
    )


def smoothstep(x: float) -> float:
    x = min(max(x, 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


class ReferenceComposer:
    """The commanded reference for the state machine's state (see the module docstring)."""

    def __init__(
        self,
        cfg: StateConfig,
        stream: StreamBuffer,
        robot_pos: np.ndarray,
        robot_quat: np.ndarray,
        tick_s: float,
    ):
        self.cfg, self.stream, self.tick_ns = cfg, stream, int(tick_s * 1e9)
        self.align = Alignment()
        self.safe = safe_stand_pose(robot_pos, robot_quat)
        self.current = kinematic_sample(self.safe)  # last commanded sample
        self._from: Pose = self.safe
        self._blend_s, self._blend_t0 = 0.0, 0
        self.pure_stream = False  # the last command was the live stream itself (no blend/hold)

    def on_transition(
        self, old: State, new: State, now_ns: int, robot_pos, robot_quat, held_s: float
    ) -> None:
        self._from, self._blend_t0 = self.current.pose, now_ns
        if new is State.RECOVERING:
            self.align = Alignment.onto(self.stream.latest.pose, robot_pos, robot_quat)
            self._blend_s = self.cfg.recover_blend_s
        elif new is State.STALE:
            self.safe = safe_stand_pose(robot_pos, robot_quat)
            self._blend_s = self.cfg.safe_blend_s
        elif new is State.TRACKING and old is State.HOLDING:
            # counted from the last tick that had a frame: a one-tick hold needs no blend, and the
            # frame that ends a hold already moves the reference on the tick it arrives
            self._blend_s = min(held_s, self.cfg.hold_blend_max_s)
            self._blend_t0 = now_ns - self.tick_ns
        elif new is State.TRACKING:
            self._blend_s = 0.0

    def command(self, state: State, now_ns: int) -> RefSample:
        w = smoothstep((now_ns - self._blend_t0) / 1e9 / self._blend_s) if self._blend_s > 0 else 1.0
        self.pure_stream = False
        if state in (State.WAITING, State.SAFE_STAND):
            out = self.current if self.current.pose is self.safe else kinematic_sample(self.safe)
        elif state is State.HOLDING:
            c = self.current
            out = replace(
                c,
                joint_vel=0 * c.joint_vel,
                body_lin_vel_w=0 * c.body_lin_vel_w,
                body_ang_vel_w=0 * c.body_ang_vel_w,
            )
        elif state is State.STALE:
            out = kinematic_sample(blend_pose(self._from, self.safe, w))
        else:  # TRACKING or RECOVERING: towards the live stream
            live = self.align.apply(self.stream.latest, velocity_weight=w)
            if w >= 1.0:
                out, self.pure_stream = live, True
            else:
                blended = kinematic_sample(blend_pose(self._from, live.pose, w))
                out = replace(blended, joint_vel=live.joint_vel, body_lin_vel_w=live.body_lin_vel_w,
                              body_ang_vel_w=live.body_ang_vel_w)  # fmt: skip
        self.current = out
        return out
