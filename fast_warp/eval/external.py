"""Released third-party controllers, each with its own observation builder, action map, gains and pose.

They run one clip at a time on a single CPU MuJoCo world (``fast_warp.eval.cpu_rollout``) in float64
NumPy. Their PD gains replace ours on the CPU model's position actuators (``apply_gains``): MuJoCo's
position actuator applies τ = kp·(q* − q) − kd·q̇ (kd implicit under implicitfast), clipped to
``forcerange`` = the policy's torque limit; armature, masses and collisions stay ours.

- ``Twist2Policy``: TWIST2's official low-level ONNX controller (1432-d, as its
  release describes it): obs_t = [mimic (35) | proprio (92)], input
  [obs_t | 10 previous obs_t, oldest first | mimic_t]; q* = q_default + 0.5·clip(a, −10, 10).
- ``MimicPolicy``: BeyondMimic / mjlab tracking exports. ``variant="no_state_estimation"`` (154-d,
  the Unitree dance policy's deploy.yaml) = [ref q (29), ref q̇ (29), anchor ori (6), pelvis ω (3),
  q − q_default (29), q̇ (29), last action (29)]; ``variant="full"`` (160-d) adds the reference
  anchor position in the robot anchor frame (3) after the command and the pelvis IMU linear
  velocity (3) before ω, as mjlab's tracking task. q* = offset + scale·a (no clip).
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from fast_warp import robot
from fast_warp.npquat import quat_conj, quat_mul, quat_to_matrix, quat_to_rotvec, roll_pitch, rotate_inv

PROJECT_ROOT = Path(__file__).resolve().parents[2]
EXTERNAL_ENV = (
    "FAST_WARP_EXTERNAL"  # folder of the released baselines (twist2/, unitree_mimic_dance1_subject2/)
)
# $FAST_WARP_EXTERNAL, else ../shared/external beside the checkout.
EXTERNAL_DIR = Path(os.environ.get(EXTERNAL_ENV) or PROJECT_ROOT.parent / "shared" / "external").expanduser()
TWIST2_ONNX = EXTERNAL_DIR / "twist2" / "twist2_1017_20k.onnx"
UNITREE_MIMIC_DIR = EXTERNAL_DIR / "unitree_mimic_dance1_subject2"
ROOT, ANCHOR = robot.body_index(robot.ROOT_BODY), robot.body_index(robot.ANCHOR_BODY)
IMU_IN_PELVIS = np.array([0.04525, 0.0, -0.08339])  # mjlab G1 imu site, pelvis frame (no rotation)


@dataclass
class PDGains:
    """Per-joint PD gains (robot.JOINT_NAMES order), torque limits (N·m) and the policy's default pose."""

    kp: np.ndarray
    kd: np.ndarray
    torque_limit: np.ndarray | None
    default_pos: np.ndarray


def apply_gains(model: mujoco.MjModel, gains: PDGains) -> None:
    """Overwrite the 29 position actuators of a CPU ``MjModel`` (actuator j drives joint j)."""
    model.actuator_gainprm[:, 0] = gains.kp
    model.actuator_biasprm[:, 0] = 0.0
    model.actuator_biasprm[:, 1] = -gains.kp
    model.actuator_biasprm[:, 2] = -gains.kd
    if gains.torque_limit is not None:
        model.actuator_forcelimited[:] = 1
        model.actuator_forcerange[:, 0] = -gains.torque_limit
        model.actuator_forcerange[:, 1] = gains.torque_limit


@dataclass
class WorldState:
    """What an external observation builder reads of the robot (float64, world frame, wxyz)."""

    qpos: np.ndarray  # (36,)
    qvel: np.ndarray  # (35,), free joint: world linear, body-frame angular velocity
    body_pos: np.ndarray  # (30, 3)
    body_quat: np.ndarray  # (30, 4)


@dataclass
class RefFrames:
    """Reference frames around the current one: k−1, k, k+1 (clamped to the clip), at ``fps``."""

    joint_pos: np.ndarray  # (3, 29)
    joint_vel: np.ndarray  # (3, 29)
    body_pos: np.ndarray  # (3, 30, 3)
    body_quat: np.ndarray  # (3, 30, 4)
    dt: float  # time between frames 0 and 2 (2/fps, or 1/fps at a clip end)
    # The motion's own velocities and CoM/CoP (read by our policies; None where a caller has none)
    body_lin_vel: np.ndarray | None = None  # (3, 30, 3) world
    body_ang_vel: np.ndarray | None = None  # (3, 30, 3) world
    com: np.ndarray | None = None  # (3, 3) world
    cop: np.ndarray | None = None  # (3, 3) world


def _session(path: Path):
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])


class Twist2Policy:
    """TWIST2's ONNX controller with its observation history, action map and gains."""

    HISTORY = 10
    ANKLES = (4, 5, 10, 11)
    DEFAULT = np.array(
        [-0.2, 0, 0, 0.4, -0.2, 0] * 2 + [0] * 3 + [0, 0.4, 0, 1.2, 0, 0, 0] + [0, -0.4, 0, 1.2, 0, 0, 0]
    )
    KP = np.array(
        [100, 100, 100, 150, 40, 40] * 2 + [150] * 3 + [40] * 4 + [4] * 3 + [40] * 4 + [4] * 3, float
    )
    KD = np.array([2, 2, 2, 4, 2, 2] * 2 + [4] * 3 + [5] * 4 + [0.2] * 3 + [5] * 4 + [0.2] * 3, float)
    name = "twist2"
    ref_offset = 1  # its motion server streams the frame one control step ahead (tar_motion_steps = 1)

    def __init__(self, onnx_path: str | Path = TWIST2_ONNX):
        self.session = _session(Path(onnx_path))
        self.gains = PDGains(self.KP, self.KD, self.KP.copy(), self.DEFAULT.astype(np.float64))
        self.last_action = np.zeros(29)
        self.history: np.ndarray | None = None

    @staticmethod
    def mimic(ref: RefFrames) -> np.ndarray:
        """[root v_xy in root frame, root z, roll, pitch, yaw rate in root frame, reference q]: 35."""
        q = ref.body_quat[1, ROOT]
        v_w = (ref.body_pos[2, ROOT] - ref.body_pos[0, ROOT]) / ref.dt
        w_w = quat_to_rotvec(quat_mul(ref.body_quat[2, ROOT], quat_conj(ref.body_quat[0, ROOT]))) / ref.dt
        v_b, w_b = rotate_inv(q, v_w), rotate_inv(q, w_w)
        return np.concatenate(
            [v_b[:2], [ref.body_pos[1, ROOT, 2]], roll_pitch(q), [w_b[2]], ref.joint_pos[1]]
        )

    def proprio(self, s: WorldState) -> np.ndarray:
        """[0.25·ω_pelvis, roll, pitch, q − q_default, 0.05·q̇ (ankles zeroed), last action]: 92."""
        dq = 0.05 * s.qvel[6:]
        dq[list(self.ANKLES)] = 0.0
        return np.concatenate(
            [0.25 * s.qvel[3:6], roll_pitch(s.qpos[3:7]), s.qpos[7:] - self.DEFAULT, dq, self.last_action]
        )

    def observation(self, s: WorldState, ref: RefFrames) -> np.ndarray:
        """The 1432-d input; pushes obs_t into the history (filled with obs_t after a reset)."""
        mimic = self.mimic(ref)
        obs_t = np.concatenate([mimic, self.proprio(s)])
        if self.history is None:
            self.history = np.tile(obs_t, (self.HISTORY, 1))
        full = np.concatenate([obs_t, self.history.reshape(-1), mimic])
        self.history = np.concatenate([self.history[1:], obs_t[None]])
        return full

    def reset(self) -> None:
        """Forget the last action and the observation history (new episode)."""
        self.last_action = np.zeros(29)
        self.history = None

    def act(self, s: WorldState, ref: RefFrames) -> np.ndarray:
        """PD target (29,) rad for state ``s`` and reference ``ref``: default pose + 0.5·clip(action)."""
        obs = self.observation(s, ref)
        (a,) = self.session.run(None, {"input": obs[None].astype(np.float32)})
        self.last_action = a[0].astype(np.float64)
        return self.DEFAULT + 0.5 * np.clip(self.last_action, -10.0, 10.0)


def _yaml_floats(text: str, key: str) -> np.ndarray:
    """A flow list ``key: [a, b, ...]`` (possibly over several lines) from a deploy.yaml."""
    m = re.search(rf"^\s*{key}:\s*\[([^\]]*)\]", text, flags=re.MULTILINE)
    if m is None:
        raise ValueError(f"deploy.yaml has no list {key!r}")
    return np.array([float(x) for x in m.group(1).replace("\n", " ").split(",") if x.strip()])


def load_deploy_yaml(path: str | Path) -> dict[str, np.ndarray]:
    """stiffness, damping, default_joint_pos, action scale and offset (29 each) of a mjlab deploy.yaml."""
    import yaml

    d = yaml.safe_load(Path(path).read_text())
    act = d["actions"]["JointPositionAction"]
    out = {k: np.asarray(d[k], dtype=np.float64) for k in ("stiffness", "damping", "default_joint_pos")}
    out["scale"] = np.asarray(act["scale"], dtype=np.float64) * np.ones(29)
    out["offset"] = np.asarray(act["offset"], dtype=np.float64) * np.ones(29)
    if list(d.get("joint_ids_map", range(29))) != list(range(29)):
        raise ValueError(f"{path}: joint_ids_map is not the identity (MuJoCo order expected)")
    for k, v in out.items():
        if v.shape != (29,):
            raise ValueError(f"{path}: {k} has shape {v.shape}, expected (29,)")
    return out


class MimicPolicy:
    """A BeyondMimic/mjlab tracking ONNX export (154-d no-state-estimation or 160-d full variant)."""

    DIMS = {"no_state_estimation": 154, "full": 160}

    def __init__(
        self,
        onnx_path: str | Path = UNITREE_MIMIC_DIR / "policy.onnx",
        deploy_yaml: str | Path | None = None,
        variant: str | None = None,
        torque_limit: np.ndarray | None = None,
        name: str = "unitree_mimic",
    ):
        onnx_path = Path(onnx_path)
        self.session = _session(onnx_path)
        inp = self.session.get_inputs()[0]
        self.input_name, dim = inp.name, int(inp.shape[-1])
        if variant is None:
            variant = {v: k for k, v in self.DIMS.items()}.get(dim)
        if variant not in self.DIMS or self.DIMS[variant] != dim:
            raise ValueError(f"{onnx_path}: input width {dim} does not match a mimic variant {self.DIMS}")
        self.variant, self.name = variant, name
        cfg = load_deploy_yaml(deploy_yaml or onnx_path.parent / "deploy.yaml")
        self.scale, self.offset = cfg["scale"], cfg["offset"]
        self.default = cfg["default_joint_pos"]
        limit = robot.EFFORT_LIMIT.copy() if torque_limit is None else torque_limit
        self.gains = PDGains(cfg["stiffness"], cfg["damping"], limit, self.default)
        self.last_action = np.zeros(29)

    def observation(self, s: WorldState, ref: RefFrames) -> np.ndarray:
        """The policy's input row for state ``s`` and reference ``ref`` (layout of ``variant``)."""
        q_a, p_a = s.body_quat[ANCHOR], s.body_pos[ANCHOR]
        ori = quat_to_matrix(quat_mul(quat_conj(q_a), ref.body_quat[1, ANCHOR]))[:, :2].reshape(-1)
        omega = s.qvel[3:6]  # pelvis angular velocity in the pelvis frame (= mjlab's gyro site frame)
        parts = [ref.joint_pos[1], ref.joint_vel[1]]
        if self.variant == "full":
            q_root = s.qpos[3:7]
            v_imu = rotate_inv(q_root, s.qvel[0:3]) + np.cross(omega, IMU_IN_PELVIS)
            parts += [rotate_inv(q_a, ref.body_pos[1, ANCHOR] - p_a), ori, v_imu]
        else:
            parts += [ori]
        parts += [omega, s.qpos[7:] - self.default, s.qvel[6:], self.last_action]
        return np.concatenate(parts)

    def reset(self) -> None:
        """Forget the last action (new episode)."""
        self.last_action = np.zeros(29)

    def act(self, s: WorldState, ref: RefFrames) -> np.ndarray:
        """PD target (29,) rad for state ``s`` and reference ``ref``: offset + scale·action."""
        obs = self.observation(s, ref)
        (a,) = self.session.run(None, {self.input_name: obs[None].astype(np.float32)})
        self.last_action = a[0].astype(np.float64)
        return self.offset + self.scale * self.last_action


def external_available(which: str) -> str | None:
    """None if the artefacts of ``which`` ("twist2" | "unitree_mimic") exist, else a skip reason."""
    need = {
        "twist2": [TWIST2_ONNX],
        "unitree_mimic": [UNITREE_MIMIC_DIR / f for f in ("policy.onnx", "deploy.yaml")],
    }
    missing = [str(p) for p in need[which] if not p.is_file()]
    if not missing:
        return None
    hint = f"set ${EXTERNAL_ENV} to the folder that holds them"
    return f"external artefacts missing: {', '.join(missing)} ({hint})"


def make_external(name: str):
    """``twist2`` or ``unitree_mimic`` (the Unitree dance1_subject2 policy)."""
    if name == "twist2":
        return Twist2Policy()
    if name == "unitree_mimic":
        return MimicPolicy()
    raise ValueError(f"unknown external policy {name!r}")
