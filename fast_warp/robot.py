"""Unitree G1 (29 DoF) constants: joint and body order, actuator gains, default pose.

Gains follow BeyondMimic/mjlab: each joint's armature is the reflected inertia of its
motor's two-stage planetary gearbox; stiffness k = armature·ω², damping d = 2ζ·armature·ω
with ω = 2π·10 Hz and ζ = 2. Waist pitch/roll and both ankle joints are driven by two 5020
motors through a linkage, taken as a nominal 1:1 pair (armature, gains and effort ×2).
Action scale α_j = 0.25·τ_max/k_p (the FAST paper's formula).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

JOINT_NAMES: tuple[str, ...] = (
    "left_hip_pitch_joint", "left_hip_roll_joint", "left_hip_yaw_joint", "left_knee_joint",
    "left_ankle_pitch_joint", "left_ankle_roll_joint",
    "right_hip_pitch_joint", "right_hip_roll_joint", "right_hip_yaw_joint", "right_knee_joint",
    "right_ankle_pitch_joint", "right_ankle_roll_joint",
    "waist_yaw_joint", "waist_roll_joint", "waist_pitch_joint",
    "left_shoulder_pitch_joint", "left_shoulder_roll_joint", "left_shoulder_yaw_joint",
    "left_elbow_joint", "left_wrist_roll_joint", "left_wrist_pitch_joint", "left_wrist_yaw_joint",
    "right_shoulder_pitch_joint", "right_shoulder_roll_joint", "right_shoulder_yaw_joint",
    "right_elbow_joint", "right_wrist_roll_joint", "right_wrist_pitch_joint", "right_wrist_yaw_joint",
)  # fmt: skip
NUM_JOINTS = len(JOINT_NAMES)

# MuJoCo body order without the world body (index b here is MuJoCo body id b + 1).
BODY_NAMES: tuple[str, ...] = (
    "pelvis",
    "left_hip_pitch_link", "left_hip_roll_link", "left_hip_yaw_link", "left_knee_link",
    "left_ankle_pitch_link", "left_ankle_roll_link",
    "right_hip_pitch_link", "right_hip_roll_link", "right_hip_yaw_link", "right_knee_link",
    "right_ankle_pitch_link", "right_ankle_roll_link",
    "waist_yaw_link", "waist_roll_link", "torso_link",
    "left_shoulder_pitch_link", "left_shoulder_roll_link", "left_shoulder_yaw_link", "left_elbow_link",
    "left_wrist_roll_link", "left_wrist_pitch_link", "left_wrist_yaw_link",
    "right_shoulder_pitch_link", "right_shoulder_roll_link", "right_shoulder_yaw_link", "right_elbow_link",
    "right_wrist_roll_link", "right_wrist_pitch_link", "right_wrist_yaw_link",
)  # fmt: skip
NUM_BODIES = len(BODY_NAMES)

ROOT_BODY = "pelvis"
ANCHOR_BODY = "torso_link"
FEET_BODIES: tuple[str, str] = ("left_ankle_roll_link", "right_ankle_roll_link")
HAND_BODIES: tuple[str, str] = ("left_wrist_yaw_link", "right_wrist_yaw_link")
# End effectors checked by the tracking-failure termination (ankles and wrists).
END_EFFECTOR_BODIES: tuple[str, ...] = FEET_BODIES + HAND_BODIES
# BeyondMimic's 14 tracked bodies (reward terms over B_target).
TRACKED_BODIES: tuple[str, ...] = (
    "pelvis", "left_hip_roll_link", "left_knee_link", "left_ankle_roll_link",
    "right_hip_roll_link", "right_knee_link", "right_ankle_roll_link", "torso_link",
    "left_shoulder_roll_link", "left_elbow_link", "left_wrist_yaw_link",
    "right_shoulder_roll_link", "right_elbow_link", "right_wrist_yaw_link",
)  # fmt: skip
# Key points the actor sees relative to the root (paper: wrists and ankles).
ACTOR_KEYPOINT_BODIES: tuple[str, ...] = END_EFFECTOR_BODIES


def body_index(name: str) -> int:
    """Index of a body in BODY_NAMES (MuJoCo body id minus one)."""
    return BODY_NAMES.index(name)


def body_indices(names: tuple[str, ...]) -> np.ndarray:
    return np.array([BODY_NAMES.index(n) for n in names], dtype=np.int32)


def _two_stage_planetary(rotor: tuple[float, float, float], gear: tuple[float, float, float]) -> float:
    """Reflected inertia at the output of a two-stage planetary gearbox (gear[0] == 1)."""
    return rotor[0] * (gear[1] * gear[2]) ** 2 + rotor[1] * gear[2] ** 2 + rotor[2]


@dataclass(frozen=True)
class Motor:
    name: str
    armature: float  # kg·m², reflected at the joint
    effort_limit: float  # N·m


MOTOR_5020 = Motor(
    "5020", _two_stage_planetary((0.139e-4, 0.017e-4, 0.169e-4), (1, 1 + 46 / 18, 1 + 56 / 16)), 25.0
)
MOTOR_7520_14 = Motor(
    "7520-14", _two_stage_planetary((0.489e-4, 0.098e-4, 0.533e-4), (1, 4.5, 1 + 48 / 22)), 88.0
)
MOTOR_7520_22 = Motor("7520-22", _two_stage_planetary((0.489e-4, 0.109e-4, 0.738e-4), (1, 4.5, 5.0)), 139.0)
MOTOR_4010 = Motor("4010", _two_stage_planetary((0.068e-4, 0.0, 0.0), (1, 5.0, 5.0)), 5.0)

NATURAL_FREQ = 2.0 * math.pi * 10.0  # rad/s
DAMPING_RATIO = 2.0


def _motor_of(joint: str) -> tuple[Motor, float]:
    """(motor, multiplicity) driving a joint; parallel pairs count twice."""
    if "ankle" in joint or joint in ("waist_pitch_joint", "waist_roll_joint"):
        return MOTOR_5020, 2.0
    if "hip_roll" in joint or "knee" in joint:
        return MOTOR_7520_22, 1.0
    if "hip_pitch" in joint or "hip_yaw" in joint or joint == "waist_yaw_joint":
        return MOTOR_7520_14, 1.0
    if "wrist_pitch" in joint or "wrist_yaw" in joint:
        return MOTOR_4010, 1.0
    return MOTOR_5020, 1.0  # shoulders, elbows, wrist roll


def _per_joint(fn) -> np.ndarray:
    return np.array([fn(*_motor_of(j)) for j in JOINT_NAMES], dtype=np.float64)


ARMATURE = _per_joint(lambda m, k: k * m.armature)
EFFORT_LIMIT = _per_joint(lambda m, k: k * m.effort_limit)
STIFFNESS = ARMATURE * NATURAL_FREQ**2
DAMPING = 2.0 * DAMPING_RATIO * ARMATURE * NATURAL_FREQ
ACTION_SCALE = 0.25 * EFFORT_LIMIT / STIFFNESS

# Default (knees-bent) pose, mjlab's KNEES_BENT keyframe: the PD offset q̂ and the reset pose.
_DEFAULT_NONZERO = {
    "left_hip_pitch_joint": -0.312, "right_hip_pitch_joint": -0.312,
    "left_knee_joint": 0.669, "right_knee_joint": 0.669,
    "left_ankle_pitch_joint": -0.363, "right_ankle_pitch_joint": -0.363,
    "left_shoulder_pitch_joint": 0.2, "right_shoulder_pitch_joint": 0.2,
    "left_shoulder_roll_joint": 0.2, "right_shoulder_roll_joint": -0.2,
    "left_elbow_joint": 0.6, "right_elbow_joint": 0.6,
}  # fmt: skip

DEFAULT_JOINT_POS = np.array([_DEFAULT_NONZERO.get(j, 0.0) for j in JOINT_NAMES], dtype=np.float64)
DEFAULT_ROOT_HEIGHT = 0.76
