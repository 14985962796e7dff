"""One clip, one CPU MuJoCo world, one external policy: the harness for released controllers.

The scene is ``fast_warp.sim.scene.build_model()`` (200 Hz physics); the policy runs every
``substeps`` = 4 physics steps (50 Hz) with its own PD gains written into the position actuators
(``external.apply_gains``). The world starts in the reference state of frame ``start`` (root pose
and velocities, joint positions and velocities) and plays the reference at 50 fps; policy step k
sees reference frame ``start + k``. After each policy step the protocol's failure test runs
(``protocols.failure_bits``) and, while tracking, the frame's errors go into a
``MetricAccumulator`` of one world, the same code the batched env evaluation uses.

Measured quantities: bodies from ``xpos``/``xquat``; root velocity ``qvel[0:3]``; feet in contact
when the foot–floor normal force exceeds 5 N (as ``kernels.contacts``); CoP = force-weighted mean
of the foot–floor contact points; CoM = ``subtree_com`` of the pelvis.

A reference whose start frame turns the root faster than ``START_ROOT_ANG_SPEED_WARN`` is almost
certainly a corrupt recording frame (TWIST2's 0807_yanjie_walk_001/005/007 begin with a 14–18 rad/s
root jump between their first two frames, which the converter's root-position test does not catch).
Starting in such a state kicks the robot by tens of degrees in yaw; controllers that never observe
the absolute heading (TWIST2) keep the offset and walk off the reference, so ``run_external`` warns.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import mujoco
import numpy as np
import torch

from fast_warp import robot
from fast_warp.eval.conditions import Conditions
from fast_warp.eval.external import PDGains, RefFrames, WorldState, apply_gains
from fast_warp.eval.metrics import FrameSample, MetricAccumulator
from fast_warp.eval.protocols import failure_bits, protocol_config
from fast_warp.kernels.terminations import TerminationConfig
from fast_warp.motions.format import Motion
from fast_warp.sim.scene import FLOOR_NAME, build_model

FOOT_FORCE_THRESHOLD = 5.0  # N
START_ROOT_ANG_SPEED_WARN = 10.0  # rad/s; inside the ten TWIST2 walking clips the root turns at <= 6.1 rad/s
_FEET = [robot.body_index(b) + 1 for b in robot.FEET_BODIES]  # MuJoCo body ids


@dataclass
class CpuEpisode:
    """Result of one clip: per-world metrics (1 world) and the played trajectory."""

    metrics: dict[str, np.ndarray]
    steps: int  # policy steps run
    failed_at: float | None  # s into the clip at the first failure, None if none
    reason: int
    qpos: np.ndarray  # (steps + 1, 36)
    body_pos: np.ndarray  # (steps + 1, 30, 3)
    body_quat: np.ndarray  # (steps + 1, 30, 4)
    com: np.ndarray  # (steps + 1, 3)
    cop: np.ndarray  # (steps + 1, 3)
    contact: np.ndarray  # (steps + 1, 2)


class CpuWorld:
    """A CPU MuJoCo G1 with a policy's PD gains."""

    def __init__(
        self,
        gains: PDGains | None = None,
        model: mujoco.MjModel | None = None,
        substeps: int = 4,
        delay_substeps: int = 0,
    ):
        self.model = model if model is not None else build_model()
        if gains is not None:
            apply_gains(self.model, gains)
        self.data = mujoco.MjData(self.model)
        self.substeps = substeps
        # Action delay: the previous PD target stays on for the first delay_substeps physics steps
        if not 0 <= delay_substeps <= substeps:
            raise ValueError(f"delay_substeps {delay_substeps}: must lie in [0, substeps = {substeps}]")
        self.delay_substeps = delay_substeps
        self._prev_target = np.zeros(self.model.nu)
        self.floor = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, FLOOR_NAME)
        self._force = np.zeros(6)

    def reset_to(self, motion: Motion, frame: int) -> None:
        """Reset the MuJoCo state to ``motion``'s root pose/velocity and joint state at ``frame``."""
        d = self.data
        mujoco.mj_resetData(self.model, d)
        d.qpos[0:3] = motion.body_pos_w[frame, 0]
        d.qpos[3:7] = motion.body_quat_w[frame, 0]
        d.qpos[7:] = motion.joint_pos[frame]
        d.qvel[0:3] = motion.body_lin_vel_w[frame, 0]
        d.qvel[3:6] = quat_to_matrix_T(d.qpos[3:7]) @ motion.body_ang_vel_w[frame, 0]
        d.qvel[6:] = motion.joint_vel[frame]
        d.ctrl[:] = motion.joint_pos[frame]
        self._prev_target = d.ctrl.copy()
        mujoco.mj_forward(self.model, d)

    def step(self, target: np.ndarray) -> None:
        """One control step: ``substeps`` physics steps of PD target ``target`` (29,) rad, with the delay."""
        for i in range(self.substeps):
            self.data.ctrl[:] = self._prev_target if i < self.delay_substeps else target
            mujoco.mj_step(self.model, self.data)
        # mj_step leaves poses and CoMs at the last substep's start; refresh them from the new qpos/qvel
        # so that metrics and failure checks read the post-step state, as TrackingEnv's do. Contacts
        # stay those of the last substep (as in TrackingEnv).
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_comPos(self.model, self.data)
        mujoco.mj_comVel(self.model, self.data)
        self._prev_target = np.array(target, dtype=np.float64)

    def state(self) -> WorldState:
        """Copy of the current qpos, qvel and the robot body poses (world body dropped)."""
        d = self.data
        return WorldState(d.qpos.copy(), d.qvel.copy(), d.xpos[1:].copy(), d.xquat[1:].copy())

    def feet(self) -> tuple[np.ndarray, np.ndarray, bool]:
        """(foot normal forces (2,), CoP (3,), CoP valid) from the foot–floor contacts."""
        m, d = self.model, self.data
        force, moment = np.zeros(2), np.zeros(3)
        for i in range(d.ncon):
            c = d.contact[i]
            g = c.geom[1] if c.geom[0] == self.floor else c.geom[0] if c.geom[1] == self.floor else -1
            if g < 0 or m.geom_bodyid[g] not in _FEET:
                continue
            mujoco.mj_contactForce(m, d, i, self._force)
            fn = self._force[0]
            if fn > 0:
                force[_FEET.index(m.geom_bodyid[g])] += fn
                moment += fn * c.pos
        total = force.sum()
        com = d.subtree_com[1]
        cop = np.array([*(moment[:2] / total if total > 1e-6 else com[:2]), 0.0])
        return force, cop, bool(total > 1e-6)

    def foot_speed_xy(self) -> np.ndarray:
        """Horizontal speed (m/s) of the left and right ankle-roll bodies, (2,)."""
        v = np.zeros(6)
        out = np.zeros(2)
        for k, b in enumerate(_FEET):
            mujoco.mj_objectVelocity(self.model, self.data, mujoco.mjtObj.mjOBJ_XBODY, b, v, 0)
            out[k] = np.linalg.norm(v[3:5])
        return out


def quat_to_matrix_T(q: np.ndarray) -> np.ndarray:
    """Transpose (world -> body) of the rotation matrix of wxyz quaternion ``q``, (3, 3)."""
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, np.asarray(q, dtype=np.float64))
    return mat.reshape(3, 3).T


def ref_frames(motion: Motion, k: int) -> RefFrames:
    """Frames k−1, k, k+1 of a motion, clamped to the clip."""
    last = motion.num_frames - 1
    idx = [max(k - 1, 0), min(k, last), min(k + 1, last)]
    f = lambda a: a[idx].astype(np.float64)  # noqa: E731
    dt = max(idx[2] - idx[0], 1) / motion.fps
    return RefFrames(
        f(motion.joint_pos), f(motion.joint_vel), f(motion.body_pos_w), f(motion.body_quat_w), dt,
        f(motion.body_lin_vel_w), f(motion.body_ang_vel_w), f(motion.com_w), f(motion.cop_w),
    )  # fmt: skip


def _sample(world: CpuWorld, motion: Motion, k: int) -> tuple[FrameSample, np.ndarray, np.ndarray, bool]:
    d = world.data
    force, cop, valid = world.feet()
    contact = (force > FOOT_FORCE_THRESHOLD).astype(np.float64)
    t = lambda x: torch.as_tensor(np.asarray(x, dtype=np.float64))[None]  # noqa: E731
    s = FrameSample(
        body_pos=t(d.xpos[1:]),
        ref_body_pos=t(motion.body_pos_w[k]),
        joint_pos=t(d.qpos[7:]),
        ref_joint_pos=t(motion.joint_pos[k]),
        root_lin_vel=t(d.qvel[0:3]),
        ref_root_lin_vel=t(motion.body_lin_vel_w[k, 0]),
        foot_contact=t(contact),
        foot_speed_xy=t(world.foot_speed_xy()),
        com=t(d.subtree_com[1]),
        cop=t(cop),
        cop_valid=t(float(valid)),
    )
    return s, cop, contact, valid


def run_external(
    policy,
    motion: Motion,
    protocol: str | TerminationConfig = "base_comparison",
    start: int = 0,
    num_steps: int | None = None,
    model: mujoco.MjModel | None = None,
    stop_on_failure: bool = True,
    conditions: Conditions | None = None,
) -> CpuEpisode:
    """Play ``motion`` from frame ``start`` for ``num_steps`` policy steps (default: to the clip's end).

    ``conditions`` (sim2sim gap): physics rate, action delay, PD-gain scale and friction of the world."""
    world = CpuWorld(policy.gains, model) if conditions is None else conditions.world(policy.gains, model)
    cfg = protocol_config(protocol) if isinstance(protocol, str) else protocol
    n = motion.num_frames - 1 - start if num_steps is None else min(num_steps, motion.num_frames - 1 - start)
    w0 = float(np.linalg.norm(motion.body_ang_vel_w[start, 0]))
    if w0 > START_ROOT_ANG_SPEED_WARN:
        warnings.warn(
            f"{motion.name}: reference frame {start} turns the root at {w0:.1f} rad/s "
            f"(> {START_ROOT_ANG_SPEED_WARN:g}): likely a corrupt first frame; the rollout starts there",
            stacklevel=2,
        )
    world.reset_to(motion, start)
    policy.reset()
    acc = MetricAccumulator(1)
    traj: dict[str, list] = {k: [] for k in ("qpos", "body_pos", "body_quat", "com", "cop", "contact")}

    def record(cop, contact):
        d = world.data
        for k, v in zip(traj, (d.qpos, d.xpos[1:], d.xquat[1:], d.subtree_com[1], cop, contact), strict=True):
            traj[k].append(np.array(v, dtype=np.float64))

    _, cop0, contact0, _ = _sample(world, motion, start)
    record(cop0, contact0)
    failed_at, reason, steps = None, 0, 0
    for k in range(n):
        world.step(
            policy.act(world.state(), ref_frames(motion, start + k + getattr(policy, "ref_offset", 0)))
        )
        steps += 1
        frame = start + k + 1
        d = world.data
        finite = bool(np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all())
        bits = failure_bits(
            cfg, d.xpos[1:], d.xquat[1:], motion.body_pos_w[frame], motion.body_quat_w[frame], finite
        )
        sample, cop, contact, _ = _sample(world, motion, frame)
        record(cop, contact)
        if bits and failed_at is None:
            failed_at, reason = (frame - start) / motion.fps, bits
            acc.end_step(torch.tensor([True]), torch.tensor([False]), torch.tensor([bits]))
            if stop_on_failure:
                break
        if frame < motion.num_frames - 1:  # the clip's last frame is not measured (as in the env)
            acc.update(sample)
    acc.end_step(torch.tensor([False]), torch.tensor([steps == n]))
    arrays = {k: np.stack(v) for k, v in traj.items()}
    return CpuEpisode(acc.result(), steps, failed_at, reason, **arrays)


def evaluate_external(
    policy, motions: list[Motion], protocol: str, conditions: Conditions | None = None
) -> tuple[dict[str, np.ndarray], list[CpuEpisode]]:
    """Every clip, one after another, from its first frame; per-motion metric arrays and episodes."""
    episodes = [run_external(policy, m, protocol, conditions=conditions) for m in motions]
    per_motion = {k: np.concatenate([e.metrics[k] for e in episodes]) for k in episodes[0].metrics}
    per_motion["reason"] = np.array([e.reason for e in episodes], dtype=np.int64)  # the rollout's own test
    return per_motion, episodes
