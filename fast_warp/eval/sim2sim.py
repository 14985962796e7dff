"""Our ONNX exports in plain CPU MuJoCo, fed only what the robot senses (sim2sim).

``DeployPolicy`` reads everything from the ONNX file's metadata (training/onnx_export.py): the
observation layout, joint order, PD gains, default pose and action scale. Its observation row is
built from ``Sensors`` (pelvis IMU orientation and gyro, joint encoders), the previous action and
the reference, never from the simulator's body positions or velocities:

- ``base_ang_vel`` = gyro; ``projected_gravity`` = IMU orientation applied to (0, 0, −1);
- ``joint_pos``/``joint_vel`` = encoders (minus the default pose); ``last_action`` = the policy's own;
- ``anchor_ori`` and ``keypoint_diff`` = forward kinematics of (IMU orientation, encoders) with the
  pelvis placed at the origin (both are invariant to the base position);
- reference terms = the motion.

``base_lin_vel`` and ``anchor_pos`` (the "full" layout, ``ESTIMATED_TERMS``) need a state estimator.
A policy that observes them is refused unless ``privileged=True``: a mode for the sim2sim gap table
only, where they are read from the CPU MuJoCo state (root velocity, root position in the kinematics).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from fast_warp import robot
from fast_warp.eval.external import PDGains, RefFrames, WorldState, _session
from fast_warp.kernels.observations import ESTIMATED_TERMS, ROBOT_ACTOR_LAYOUT, ObsNoiseConfig, ObsTerm
from fast_warp.npquat import quat_conj, quat_mul, quat_to_matrix
from fast_warp.sim.scene import build_model
from fast_warp.teleop.reference import KEYPOINTS, heading, rot_z

ROOT, ANCHOR = robot.body_index(robot.ROOT_BODY), robot.body_index(robot.ANCHOR_BODY)
SENSED_TERMS = tuple(t.name for t in ROBOT_ACTOR_LAYOUT)


@dataclass
class Sensors:
    """What the G1 measures: pelvis IMU (orientation wxyz in a world frame, gyro in the pelvis frame)
    and the joint encoders (robot.JOINT_NAMES order)."""

    imu_quat: np.ndarray  # (4,)
    gyro: np.ndarray  # (3,)
    joint_pos: np.ndarray  # (29,)
    joint_vel: np.ndarray  # (29,)

    @classmethod
    def of(cls, s: WorldState) -> Sensors:
        """An ideal IMU at the pelvis and ideal encoders (MuJoCo's free-joint ω is in the body frame)."""
        return cls(s.qpos[3:7].copy(), s.qvel[3:6].copy(), s.qpos[7:].copy(), s.qvel[6:].copy())


def _floats(meta: dict[str, str], key: str, path: Path) -> np.ndarray:
    if key not in meta:
        raise ValueError(f"{path}: metadata has no {key!r} (not an export of fast_warp.export onnx?)")
    v = np.array(meta[key].split(","), dtype=np.float64)
    if v.shape != (robot.NUM_JOINTS,):
        raise ValueError(f"{path}: metadata {key!r} has {v.size} values, expected {robot.NUM_JOINTS}")
    return v


def _six_d(q: np.ndarray) -> np.ndarray:
    return quat_to_matrix(q)[:, :2].reshape(-1)


def _heading_rel(q: np.ndarray, p: np.ndarray, origin: np.ndarray) -> np.ndarray:
    return (p - origin) @ rot_z(heading(q))


class DeployPolicy:
    """An ONNX export of ours as a CPU-MuJoCo controller (the ``run_external`` interface)."""

    ref_offset = 0  # observation at step k pairs the robot state with reference frame k (as the env)

    def __init__(
        self,
        path: str | Path,
        privileged: bool = False,
        obs_noise: float = 0.0,
        seed: int = 0,
        deploy_yaml: str | Path | None = None,
    ):
        """``deploy_yaml``: gains, default pose and action map from a deploy.yaml (as the robot reads
        them, ``load_deploy_yaml``) instead of the ONNX metadata; its observation list must match."""
        self.path = path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such ONNX file")
        self.session = _session(path)
        meta = self.session.get_modelmeta().custom_metadata_map
        self.input_name = self.session.get_inputs()[0].name
        if "observation_layout" not in meta:
            raise ValueError(
                f"{path}: metadata has no 'observation_layout' (export with fast_warp.export onnx)"
            )
        if tuple(meta.get("joint_names", "").split(",")) != robot.JOINT_NAMES:
            raise ValueError(f"{path}: metadata joint_names differ from fast_warp.robot.JOINT_NAMES")
        terms = json.loads(meta["observation_layout"])["terms"]
        self.layout = tuple(ObsTerm(t["name"], t["size"], t["frame"], t["description"]) for t in terms)
        names = [t.name for t in self.layout]
        unknown = [n for n in names if n not in SENSED_TERMS + ESTIMATED_TERMS]
        if unknown:
            raise ValueError(f"{path}: observation terms {unknown} are not actor terms this harness builds")
        self.estimated = [n for n in names if n in ESTIMATED_TERMS]
        if self.estimated and not privileged:
            raise ValueError(
                f"{path}: observes {', '.join(self.estimated)}, which the robot does not sense (needs a "
                "state estimator); train the robot-side preset (--env.actor_obs robot) or, for the "
                "sim2sim gap table only, run it with --privileged"
            )
        if privileged and not self.estimated:
            raise ValueError(f"{path}: --privileged has no effect: the policy observes only sensed terms")
        self.privileged = privileged
        self.name = path.stem + (" (privileged)" if self.estimated else "")
        if deploy_yaml is None:
            self.default = self.offset = _floats(meta, "default_joint_pos", path)
            self.scale = _floats(meta, "action_scale", path)
            kp, kd = _floats(meta, "stiffness", path), _floats(meta, "damping", path)
        else:
            kp, kd = self._read_deploy_yaml(Path(deploy_yaml))
        self.gains = PDGains(kp, kd, robot.EFFORT_LIMIT.copy(), self.default)
        self.noise = obs_noise * ObsNoiseConfig().scale_vector(self.layout).astype(np.float64)
        self.rng = np.random.default_rng(seed)
        self._fk_model = build_model()
        self._fk = mujoco.MjData(self._fk_model)
        self.last_action = np.zeros(robot.NUM_JOINTS)

    def reset(self) -> None:
        """Forget the last action (new episode)."""
        self.last_action = np.zeros(robot.NUM_JOINTS)

    def _kinematics(self, sen: Sensors, root_pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Body positions and orientations (30, 3), (30, 4) from IMU orientation + encoders."""
        d = self._fk
        d.qpos[0:3], d.qpos[3:7], d.qpos[7:] = root_pos, sen.imu_quat, sen.joint_pos
        mujoco.mj_kinematics(self._fk_model, d)
        return d.xpos[1:].copy(), d.xquat[1:].copy()

    def terms(self, sen: Sensors, ref: RefFrames, s: WorldState | None = None) -> dict[str, np.ndarray]:
        """Every term by name; ``s`` (the simulator state) only for the privileged ESTIMATED_TERMS."""
        # The pelvis at the origin unless privileged: no sensed term depends on the base position.
        root = s.qpos[0:3] if (self.privileged and s is not None) else np.zeros(3)
        pos, quat = self._kinematics(sen, root)
        r_root = quat_to_matrix(sen.imu_quat)
        q_anchor = quat[ANCHOR]
        rp, rq = ref.body_pos[1], ref.body_quat[1]
        r_ref = quat_to_matrix(rq[ROOT])
        kp_ref = _heading_rel(rq[ROOT], rp[KEYPOINTS], rp[ROOT])
        kp_rob = _heading_rel(sen.imu_quat, pos[KEYPOINTS], pos[ROOT])
        out = {
            "base_ang_vel": sen.gyro,
            "anchor_ori": _six_d(quat_mul(quat_conj(q_anchor), rq[ANCHOR])),
            "projected_gravity": r_root.T @ np.array([0.0, 0.0, -1.0]),
            "joint_pos": sen.joint_pos - self.default,
            "joint_vel": sen.joint_vel,
            "last_action": self.last_action,
            "ref_joint_pos": ref.joint_pos[1],
            "ref_joint_vel": ref.joint_vel[1],
            "keypoint_diff": (kp_ref - kp_rob).reshape(-1),
            "ref_root_lin_vel": r_ref.T @ ref.body_lin_vel[1, ROOT],
            "ref_root_ang_vel": r_ref.T @ ref.body_ang_vel[1, ROOT],
            "ref_com": _heading_rel(rq[ROOT], ref.com[1], rp[ROOT]),
            "ref_cop": _heading_rel(rq[ROOT], ref.cop[1], rp[ROOT]),
        }
        if self.privileged and s is not None:
            out["base_lin_vel"] = r_root.T @ s.qvel[0:3]
            out["anchor_pos"] = quat_to_matrix(q_anchor).T @ (rp[ANCHOR] - pos[ANCHOR])
        return out

    def observation(self, s: WorldState, ref: RefFrames) -> np.ndarray:
        """The actor observation row for ``s`` and ``ref``, built from sensor-like terms (plus noise)."""
        t = self.terms(Sensors.of(s), ref, s if self.privileged else None)
        row = np.concatenate([t[term.name] for term in self.layout])
        if self.noise.any():
            row = row + self.rng.uniform(-1.0, 1.0, row.shape) * self.noise
        return row

    def act(self, s: WorldState, ref: RefFrames) -> np.ndarray:
        """PD target (29,) rad for ``s`` and ``ref``: offset + scale·action."""
        obs = self.observation(s, ref)
        (a,) = self.session.run(None, {self.input_name: obs[None].astype(np.float32)})
        self.last_action = a[0].astype(np.float64)
        return self.offset + self.scale * self.last_action

    def _read_deploy_yaml(self, path: Path) -> tuple[np.ndarray, np.ndarray]:
        from fast_warp.eval.external import load_deploy_yaml
        from fast_warp.export.deploy import deploy_terms, observation_terms

        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such deploy.yaml")
        want = [(n, size) for n, size, _ in deploy_terms([(t.name, t.size) for t in self.layout])]
        got = observation_terms(path)
        if got != want:
            raise ValueError(f"{path}: observations {got} do not match {self.path.name}'s layout {want}")
        cfg = load_deploy_yaml(path)
        self.default, self.scale, self.offset = cfg["default_joint_pos"], cfg["scale"], cfg["offset"]
        return cfg["stiffness"], cfg["damping"]
