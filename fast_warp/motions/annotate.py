"""Root + joint trajectory -> annotated 50 fps Motion (bodies, velocities, CoM, CoP, contacts).

Forward kinematics runs the G1 scene on the CPU (``mujoco.mj_kinematics`` per frame). Velocities
are central differences (one-sided at the ends); angular ones use the SO(3) log of
q(t+1)·q(t−1)⁻¹ in the world frame. Contact and CoP definitions: docs/motions.md.
"""

from __future__ import annotations

import functools
import warnings
from dataclasses import dataclass

import mujoco
import numpy as np

from fast_warp import robot
from fast_warp.motions.format import Motion, MotionFormatError
from fast_warp.npquat import (
    quat_conj,
    quat_mul,
    quat_normalize,
    quat_sign_continuous,
    quat_slerp,
    quat_to_rotvec,
)
from fast_warp.sim.scene import FOOT_GEOM_RE, build_model, geom_ids

TARGET_FPS = 50.0


class MotionWarning(UserWarning):
    """A clip converts, but something in it deserves a look (e.g. feet below the floor)."""


@dataclass
class ContactConfig:
    """Foot contact on the kinematic reference (heights in m above the z = 0 ground).

    A foot is in contact when its lowest collision point is below ``height_threshold`` and the
    horizontal speed of its centre is below ``speed_threshold``. Retargeted clips hover a few cm
    and slide or roll heel-to-toe during stance, hence the loose defaults; with them the TWIST2
    walks give ~62 % single / ~37 % double support and ≤ 2 % flight (swing feet move > 1 m/s).
    """

    height_threshold: float = 0.05  # m, lowest foot point below this: foot may be in contact
    speed_threshold: float = 0.8  # m/s, and horizontal foot-centre speed below this
    cop_height_band: float = 0.02  # m, foot points within this height of the ground carry CoP weight


def angular_velocity_world(quat: np.ndarray, dt: float) -> np.ndarray:
    """World-frame ω from (T, ..., 4) wxyz orientations: central SO(3) log differences."""
    omega = np.empty(quat.shape[:-1] + (3,))
    omega[1:-1] = quat_to_rotvec(quat_mul(quat[2:], quat_conj(quat[:-2]))) / (2.0 * dt)
    omega[0] = quat_to_rotvec(quat_mul(quat[1], quat_conj(quat[0]))) / dt
    omega[-1] = quat_to_rotvec(quat_mul(quat[-1], quat_conj(quat[-2]))) / dt
    return omega


# ---------------------------------------------------------------------------- kinematics
@functools.cache
def _scene() -> tuple[mujoco.MjModel, np.ndarray]:
    """The compiled G1 scene and its foot capsule geom ids, (2, 7) left then right."""
    model = build_model()
    ids = geom_ids(model, FOOT_GEOM_RE)
    feet = [sorted(i for i in ids if model.geom(i).name.startswith(side)) for side in ("left", "right")]
    return model, np.array(feet, dtype=np.int32)


def forward_kinematics(
    root_pos: np.ndarray, root_quat_wxyz: np.ndarray, joint_pos: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per-frame G1 kinematics: body_pos (T,30,3), body_quat (T,30,4), com (T,3), foot_points (T,2,K,3).

    foot_points are the lowest points (end point minus radius in z) of both ends of each foot
    collision capsule, K = 14 per foot. com is the mass-weighted mean of body inertial frames.
    """
    model, foot_geoms = _scene()
    data = mujoco.MjData(model)
    num_frames = root_pos.shape[0]
    flat_geoms = foot_geoms.reshape(-1)
    body_pos = np.empty((num_frames, robot.NUM_BODIES, 3))
    body_quat = np.empty((num_frames, robot.NUM_BODIES, 4))
    inertial_pos = np.empty((num_frames, robot.NUM_BODIES, 3))
    geom_pos = np.empty((num_frames, flat_geoms.size, 3))
    geom_axis = np.empty((num_frames, flat_geoms.size, 3))
    for t in range(num_frames):
        data.qpos[:3] = root_pos[t]
        data.qpos[3:7] = root_quat_wxyz[t]
        data.qpos[7:] = joint_pos[t]
        mujoco.mj_kinematics(model, data)
        body_pos[t] = data.xpos[1:]
        body_quat[t] = data.xquat[1:]
        inertial_pos[t] = data.xipos[1:]
        geom_pos[t] = data.geom_xpos[flat_geoms]
        geom_axis[t] = data.geom_xmat[flat_geoms][:, [2, 5, 8]]  # local z axis = capsule axis
    mass = model.body_mass[1:]
    com = np.einsum("tbk,b->tk", inertial_pos, mass) / mass.sum()
    radius = model.geom_size[flat_geoms, 0][None, :, None]
    half_length = model.geom_size[flat_geoms, 1][None, :, None]
    ends = np.stack([geom_pos + half_length * geom_axis, geom_pos - half_length * geom_axis], axis=2)
    ends[..., 2] -= radius
    foot_points = ends.reshape(num_frames, 2, -1, 3)
    return body_pos, body_quat, com, foot_points


# ---------------------------------------------------------------------------- contacts and CoP
def contact_masks(foot_points: np.ndarray, dt: float, cfg: ContactConfig) -> np.ndarray:
    """(T, 2) bool: low lowest point and slow horizontal foot-centre speed."""
    height = foot_points[..., 2].min(axis=-1)
    centre_xy = foot_points[..., :2].mean(axis=-2)
    speed = np.linalg.norm(np.gradient(centre_xy, dt, axis=0), axis=-1)
    return (height < cfg.height_threshold) & (speed < cfg.speed_threshold)


def centre_of_pressure(
    foot_points: np.ndarray, contact: np.ndarray, com: np.ndarray, cfg: ContactConfig
) -> np.ndarray:
    """(T, 3) reference CoP on the ground (z = 0).

    Height-weighted centroid of the contact feet's points, weight 1 − h/band clipped to [0, 1]
    (h = height above ground, points below ground weigh 1). A contact foot with no point in the
    band contributes its centre with weight 1. No foot in contact (flight): CoM ground projection.
    """
    height = np.maximum(foot_points[..., 2], 0.0)
    weight = np.clip(1.0 - height / cfg.cop_height_band, 0.0, 1.0)  # (T, 2, K)
    foot_weight = weight.sum(axis=-1)  # (T, 2)
    weighted_xy = np.einsum("tfk,tfki->tfi", weight, foot_points[..., :2])
    centroid = weighted_xy / np.maximum(foot_weight, 1e-12)[..., None]
    centre = foot_points[..., :2].mean(axis=-2)
    in_band = foot_weight > 0.0
    foot_xy = np.where(in_band[..., None], centroid, centre)
    foot_w = np.where(contact, np.where(in_band, foot_weight, 1.0), 0.0)
    total = foot_w.sum(axis=-1)
    cop = np.zeros((foot_points.shape[0], 3))
    supported = total > 0.0
    cop[:, :2] = np.einsum("tf,tfi->ti", foot_w, foot_xy) / np.maximum(total, 1e-12)[:, None]
    cop[~supported, :2] = com[~supported, :2]
    return cop


# ---------------------------------------------------------------------------- resampling
def _check_input(name: str, a: np.ndarray, width: int, num_frames: int | None) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != width:
        raise MotionFormatError(f"{name}: shape {a.shape}, expected (T, {width})")
    if num_frames is not None and a.shape[0] != num_frames:
        raise MotionFormatError(f"{name}: {a.shape[0]} frames, expected {num_frames} like root_pos")
    bad = ~np.isfinite(a).all(axis=1)
    if bad.any():
        raise MotionFormatError(f"{name}: not finite at frame {int(np.argmax(bad))}")
    return a


def resample(
    root_pos: np.ndarray,
    root_quat: np.ndarray,
    joint_pos: np.ndarray,
    fps: float,
    target_fps: float = TARGET_FPS,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Resample to target_fps over the same duration: linear for positions/joints, slerp for the root."""
    num_in = root_pos.shape[0]
    num_out = int(np.floor((num_in - 1) / fps * target_fps + 1e-6)) + 1
    src = np.arange(num_out) / target_fps * fps
    idx = np.minimum(np.floor(src).astype(np.int64), num_in - 2)
    alpha = src - idx
    a = alpha[:, None]
    pos = (1 - a) * root_pos[idx] + a * root_pos[idx + 1]
    joints = (1 - a) * joint_pos[idx] + a * joint_pos[idx + 1]
    quat = quat_slerp(root_quat[idx], root_quat[idx + 1], alpha)
    return pos, quat_sign_continuous(quat), joints


def annotate(
    root_pos: np.ndarray,
    root_quat_wxyz: np.ndarray,
    joint_pos: np.ndarray,
    fps: float,
    *,
    name: str,
    source: str = "",
    licence: str = "",
    preprocessing: list[str] | None = None,
    contact_cfg: ContactConfig | None = None,
    floor_warn_depth: float | None = 0.02,
) -> Motion:
    """Build a validated 50 fps Motion from a root trajectory and joint angles at ``fps``.

    Issues a ``MotionWarning`` when the lowest foot point sits more than ``floor_warn_depth`` m below
    the floor (None: no check)."""
    cfg = contact_cfg or ContactConfig()
    if not np.isfinite(fps) or fps <= 0:
        raise MotionFormatError(f"fps must be positive, got {fps!r}")
    root_pos = _check_input("root_pos", root_pos, 3, None)
    num_frames = root_pos.shape[0]
    if num_frames < 2:
        raise MotionFormatError(f"root_pos: {num_frames} frames, need at least 2")
    root_quat = _check_input("root_quat", root_quat_wxyz, 4, num_frames)
    joint_pos = _check_input("joint_pos", joint_pos, robot.NUM_JOINTS, num_frames)
    norm = np.linalg.norm(root_quat, axis=1)
    if (norm < 1e-6).any():
        raise MotionFormatError(f"root_quat: zero quaternion at frame {int(np.argmax(norm < 1e-6))}")
    root_quat = quat_sign_continuous(root_quat / norm[:, None])
    steps = list(preprocessing or [])
    if abs(fps - TARGET_FPS) > 1e-6:
        root_pos, root_quat, joint_pos = resample(root_pos, root_quat, joint_pos, fps)
        steps.append(f"resampled from {fps:g} fps to {TARGET_FPS:g} fps (linear, root rotation slerp)")
    dt = 1.0 / TARGET_FPS

    body_pos, body_quat, com, foot_points = forward_kinematics(root_pos, root_quat, joint_pos)
    lowest = foot_points[..., 2].min(axis=(1, 2))
    if floor_warn_depth is not None and (deep := np.flatnonzero(lowest < -floor_warn_depth)).size:
        warnings.warn(
            MotionWarning(
                f"{name}: reference feet sit more than {100 * floor_warn_depth:g} cm below the floor in "
                f"{deep.size} of {lowest.size} frames (deepest {-100 * lowest.min():.1f} cm, first at "
                f"frame {deep[0]}); a height adjustment (corpus 'height') or a retargeting fix is needed"
            ),
            stacklevel=2,
        )
    contact = contact_masks(foot_points, dt, cfg)
    cop = centre_of_pressure(foot_points, contact, com, cfg)
    f32 = np.float32
    motion = Motion(
        name=name,
        joint_pos=joint_pos.astype(f32),
        joint_vel=np.gradient(joint_pos, dt, axis=0).astype(f32),
        body_pos_w=body_pos.astype(f32),
        body_quat_w=quat_normalize(body_quat).astype(f32),
        body_lin_vel_w=np.gradient(body_pos, dt, axis=0).astype(f32),
        body_ang_vel_w=angular_velocity_world(body_quat, dt).astype(f32),
        com_w=com.astype(f32),
        cop_w=cop.astype(f32),
        contact=contact.astype(f32),
        fps=TARGET_FPS,
        source=source,
        licence=licence,
        fps_origin=float(fps),
        preprocessing=steps,
    )
    motion.validate()
    return motion
