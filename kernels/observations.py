"""Actor and privileged-critic observations, written by one kernel each into the policy buffers.

The layouts are declared once, as data (``ACTOR_LAYOUT``, ``CRITIC_LAYOUT``): ordered ``ObsTerm``
tuples (name, size, frame, description). The kernels write the terms in exactly that order; the
tests check every named slice against a float64 NumPy reference. ``docs/observations.md`` lists
them. The critic row starts with the actor terms (noise-free), followed by privileged terms.

Frames: *root* = pelvis frame; *heading(root)* = world frame rotated by the root's yaw only
(z up); *anchor* = torso_link frame. World inputs are in metres, m/s and rad/s. A "6D" rotation
is the first two columns of the rotation matrix, flattened row by row
(R00, R01, R10, R11, R20, R21), as BeyondMimic's ``motion_anchor_ori_b``.

Inputs are the persistent device arrays of one kinematic state (call ``mjw.forward`` after the
physics step so that ``xpos``/``xquat``/body velocities and ``qpos``/``qvel`` agree).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, fields
from typing import NamedTuple

import numpy as np
import warp as wp

from fast_warp import robot
from fast_warp.kernels.quat import quat_conj, quat_mul, quat_rotate_inv, quat_to_matrix, yaw_quat
from fast_warp.kernels.randomization import make_counter


class ObsTerm(NamedTuple):
    """One observation term: name, width (floats), expressed frame and a one-line description."""

    name: str
    size: int
    frame: str
    description: str


_NKA = len(robot.ACTOR_KEYPOINT_BODIES)
_NTB = len(robot.TRACKED_BODIES)
_NJ = robot.NUM_JOINTS

ACTOR_LAYOUT: tuple[ObsTerm, ...] = (
    ObsTerm("base_lin_vel", 3, "root", "robot root (pelvis) linear velocity, m/s"),
    ObsTerm("base_ang_vel", 3, "root", "robot root angular velocity, rad/s"),
    ObsTerm("anchor_pos", 3, "anchor", "reference anchor (torso) position relative to the robot anchor, m"),
    ObsTerm("anchor_ori", 6, "anchor", "reference anchor orientation relative to the robot anchor, 6D"),
    ObsTerm("projected_gravity", 3, "root", "unit gravity direction (0, 0, -1) in the robot root frame"),
    ObsTerm("joint_pos", _NJ, "joint", "joint positions minus the per-world default pose, rad"),
    ObsTerm("joint_vel", _NJ, "joint", "joint velocities, rad/s"),
    ObsTerm("last_action", _NJ, "action", "previous policy action (raw, unscaled)"),
    ObsTerm("ref_joint_pos", _NJ, "joint", "reference joint positions, rad"),
    ObsTerm("ref_joint_vel", _NJ, "joint", "reference joint velocities, rad/s"),
    ObsTerm(
        "keypoint_diff",
        3 * _NKA,
        "heading(root)",
        "per ACTOR_KEYPOINT_BODIES: (ref key point − ref root) in the ref heading frame minus "
        "(robot key point − robot root) in the robot heading frame, m",
    ),
    ObsTerm("ref_root_lin_vel", 3, "ref root", "reference root linear velocity, m/s"),
    ObsTerm("ref_root_ang_vel", 3, "ref root", "reference root angular velocity, rad/s"),
    ObsTerm("ref_com", 3, "heading(ref root)", "reference CoM minus reference root position, m"),
    ObsTerm("ref_cop", 3, "heading(ref root)", "reference CoP minus reference root position, m"),
)

# Terms a robot without a state estimator cannot observe: the base linear velocity and the global
# base position (anchor_pos compares the reference anchor with the robot's world position). The
# "robot" layout drops them, as BeyondMimic's variant without state estimation; every other term is
# the IMU (orientation, gyro), joint encoders, the previous action, forward kinematics or the reference.
ESTIMATED_TERMS: tuple[str, ...] = ("base_lin_vel", "anchor_pos")
ROBOT_ACTOR_LAYOUT: tuple[ObsTerm, ...] = tuple(t for t in ACTOR_LAYOUT if t.name not in ESTIMATED_TERMS)
ACTOR_LAYOUTS: dict[str, tuple[ObsTerm, ...]] = {"full": ACTOR_LAYOUT, "robot": ROBOT_ACTOR_LAYOUT}

# The CoM-aware observations: the reference CoM/CoP (actor) and the robot's CoM/CoP (critic). The
# "w.o. CoM" ablation (EnvConfig.com_aware=False) drops them along with the CoM-aware rewards, as the
# paper's variant "without CoM-related observations and objectives" does.
COM_TERMS: tuple[str, ...] = ("ref_com", "ref_cop", "com", "cop")


def _without_com(layout: tuple[ObsTerm, ...], com_obs: bool) -> tuple[ObsTerm, ...]:
    return layout if com_obs else tuple(t for t in layout if t.name not in COM_TERMS)


def actor_layout(name: str, com_obs: bool = True) -> tuple[ObsTerm, ...]:
    """Actor layout ``EnvConfig.actor_obs`` ("full" | "robot"); without COM_TERMS if not com_obs."""
    if name not in ACTOR_LAYOUTS:
        raise ValueError(
            f"actor_obs {name!r}: unknown actor observation layout, expected one of {list(ACTOR_LAYOUTS)}"
        )
    return _without_com(ACTOR_LAYOUTS[name], com_obs)


CRITIC_LAYOUT: tuple[ObsTerm, ...] = ACTOR_LAYOUT + (
    ObsTerm("contact", 2, "-", "robot foot contact mask (left, right), 0/1"),
    ObsTerm("com", 3, "heading(root)", "robot CoM minus robot root position, m"),
    ObsTerm("cop", 3, "heading(root)", "robot CoP minus robot root position, m"),
    ObsTerm("body_pos", 3 * _NTB, "root", "TRACKED_BODIES positions relative to the robot root, m"),
    ObsTerm("body_ori", 6 * _NTB, "root", "TRACKED_BODIES orientations relative to the robot root, 6D"),
    ObsTerm(
        "keypoint_diff_all",
        3 * _NTB,
        "heading(root)",
        "keypoint_diff for all TRACKED_BODIES, m",
    ),
    ObsTerm("ref_contact", 2, "-", "reference foot contact mask (left, right), 0/1"),
)


def critic_layout(com_obs: bool = True) -> tuple[ObsTerm, ...]:
    """CRITIC_LAYOUT, without COM_TERMS if not com_obs (the w.o. CoM ablation)."""
    return _without_com(CRITIC_LAYOUT, com_obs)


def match_actor_layout(terms: list[tuple[str, int]]) -> tuple[str, bool] | None:
    """(ACTOR_LAYOUTS name, com_obs) of the layout whose (name, size) terms are ``terms``; None if none."""
    for name in ACTOR_LAYOUTS:
        for com_obs in (True, False):
            if terms == [(t.name, t.size) for t in actor_layout(name, com_obs)]:
                return name, com_obs
    return None


def layout_dim(layout: tuple[ObsTerm, ...]) -> int:
    """Total width of an observation row."""
    return sum(t.size for t in layout)


def layout_slices(layout: tuple[ObsTerm, ...]) -> dict[str, slice]:
    """Column slice of every term, by name."""
    out, c = {}, 0
    for t in layout:
        out[t.name] = slice(c, c + t.size)
        c += t.size
    return out


def layout_to_json(layout: tuple[ObsTerm, ...]) -> str:
    """JSON description of a layout (exported with every policy)."""
    sl = layout_slices(layout)
    terms = [
        {
            "name": t.name,
            "start": sl[t.name].start,
            "size": t.size,
            "frame": t.frame,
            "description": t.description,
        }
        for t in layout
    ]
    return json.dumps({"dim": layout_dim(layout), "terms": terms})


@dataclass
class ObsNoiseConfig:
    """Half-widths a of the uniform actor noise U[−a, a], per term (terms not listed: 0)."""

    base_lin_vel: float = 0.5
    base_ang_vel: float = 0.2
    anchor_pos: float = 0.25
    anchor_ori: float = 0.05
    projected_gravity: float = 0.05
    joint_pos: float = 0.01
    joint_vel: float = 0.5
    keypoint_diff: float = 0.0

    def scale_vector(self, layout: tuple[ObsTerm, ...] = ACTOR_LAYOUT) -> np.ndarray:
        """(D,) float32 per-column noise half-width for ``layout`` (noise of terms it drops is unused)."""
        known = {f.name for f in fields(self)}
        unknown = known - {t.name for t in ACTOR_LAYOUT}
        if unknown:
            raise ValueError(f"noise for terms not in the layout: {sorted(unknown)}")
        return np.concatenate([np.full(t.size, getattr(self, t.name, 0.0), np.float32) for t in layout])


@dataclass
class ObsInputs:
    """Device arrays read by the observation kernels (persistent buffers; build once).

    Robot: ``qpos`` (N, 36), ``qvel`` (N, 35) float32; ``xpos`` (N, 31) vec3, ``xquat`` (N, 31)
    quat wxyz; ``body_lin_vel``/``body_ang_vel`` (N, 31) vec3, world frame, body-origin velocity;
    ``com``/``cop`` (N,) vec3 world; ``contact`` (N, 2) float32; ``last_action`` and
    ``default_joint_pos`` (N, 29) float32. Reference: ``ref_joint_pos``/``ref_joint_vel`` (N, 29);
    ``ref_body_pos``/``ref_body_lin_vel``/``ref_body_ang_vel`` (N, 30) vec3 world,
    ``ref_body_quat`` (N, 30) quat wxyz; ``ref_com``/``ref_cop`` (N,) vec3; ``ref_contact`` (N, 2).
    """

    qpos: wp.array
    qvel: wp.array
    xpos: wp.array
    xquat: wp.array
    body_lin_vel: wp.array
    body_ang_vel: wp.array
    com: wp.array
    cop: wp.array
    contact: wp.array
    last_action: wp.array
    default_joint_pos: wp.array
    ref_joint_pos: wp.array
    ref_joint_vel: wp.array
    ref_body_pos: wp.array
    ref_body_quat: wp.array
    ref_body_lin_vel: wp.array
    ref_body_ang_vel: wp.array
    ref_com: wp.array
    ref_cop: wp.array
    ref_contact: wp.array


# ------------------------------------------------------------------------------------ device helpers
@wp.func
def _put3(out: wp.array2d(dtype=float), i: int, c: int, v: wp.vec3) -> int:
    out[i, c] = v[0]
    out[i, c + 1] = v[1]
    out[i, c + 2] = v[2]
    return c + 3


@wp.func
def _put6d(out: wp.array2d(dtype=float), i: int, c: int, q: wp.quat) -> int:
    """First two columns of R(q), row by row."""
    m = quat_to_matrix(q)
    for r in range(3):
        out[i, c + 2 * r] = m[r, 0]
        out[i, c + 2 * r + 1] = m[r, 1]
    return c + 6


@wp.func
def _in_heading(q: wp.quat, p: wp.vec3, origin: wp.vec3) -> wp.vec3:
    """(p − origin) in the heading (yaw-only) frame of orientation q."""
    return quat_rotate_inv(yaw_quat(q), p - origin)


@wp.func
def _keypoint_diff(
    xpos: wp.array2d(dtype=wp.vec3),
    xquat: wp.array2d(dtype=wp.quat),
    ref_body_pos: wp.array2d(dtype=wp.vec3),
    ref_body_quat: wp.array2d(dtype=wp.quat),
    i: int,
    b: int,
) -> wp.vec3:
    """Reference minus robot key point b, each relative to its root in its heading frame."""
    ref = _in_heading(ref_body_quat[i, 0], ref_body_pos[i, b], ref_body_pos[i, 0])
    rob = _in_heading(xquat[i, 1], xpos[i, b + 1], xpos[i, 1])
    return ref - rob


@wp.func
def _write_actor_terms(
    i: int,
    qpos: wp.array2d(dtype=float),
    qvel: wp.array2d(dtype=float),
    xpos: wp.array2d(dtype=wp.vec3),
    xquat: wp.array2d(dtype=wp.quat),
    body_lin_vel: wp.array2d(dtype=wp.vec3),
    body_ang_vel: wp.array2d(dtype=wp.vec3),
    last_action: wp.array2d(dtype=float),
    default_joint_pos: wp.array2d(dtype=float),
    ref_joint_pos: wp.array2d(dtype=float),
    ref_joint_vel: wp.array2d(dtype=float),
    ref_body_pos: wp.array2d(dtype=wp.vec3),
    ref_body_quat: wp.array2d(dtype=wp.quat),
    ref_body_lin_vel: wp.array2d(dtype=wp.vec3),
    ref_body_ang_vel: wp.array2d(dtype=wp.vec3),
    ref_com: wp.array(dtype=wp.vec3),
    ref_cop: wp.array(dtype=wp.vec3),
    keypoints: wp.array(dtype=int),
    anchor: int,
    robot_side: int,
    com_obs: int,
    out: wp.array2d(dtype=float),
) -> int:
    """Noise-free ACTOR_LAYOUT (robot_side: ROBOT_ACTOR_LAYOUT; com_obs 0: without ref_com/ref_cop)
    terms of world i into out[i]; returns D."""
    q_root = xquat[i, 1]
    c = int(0)  # noqa: UP018  (a Warp dynamic variable: reassigned in branches)
    if robot_side == 0:
        c = _put3(out, i, c, quat_rotate_inv(q_root, body_lin_vel[i, 1]))
    c = _put3(out, i, c, quat_rotate_inv(q_root, body_ang_vel[i, 1]))
    q_anchor = xquat[i, anchor + 1]
    if robot_side == 0:
        c = _put3(out, i, c, quat_rotate_inv(q_anchor, ref_body_pos[i, anchor] - xpos[i, anchor + 1]))
    c = _put6d(out, i, c, quat_mul(quat_conj(q_anchor), ref_body_quat[i, anchor]))
    c = _put3(out, i, c, quat_rotate_inv(q_root, wp.vec3(0.0, 0.0, -1.0)))
    nj = ref_joint_pos.shape[1]
    for j in range(nj):
        out[i, c + j] = qpos[i, 7 + j] - default_joint_pos[i, j]
        out[i, c + nj + j] = qvel[i, 6 + j]
        out[i, c + 2 * nj + j] = last_action[i, j]
        out[i, c + 3 * nj + j] = ref_joint_pos[i, j]
        out[i, c + 4 * nj + j] = ref_joint_vel[i, j]
    c += 5 * nj
    for k in range(keypoints.shape[0]):
        c = _put3(out, i, c, _keypoint_diff(xpos, xquat, ref_body_pos, ref_body_quat, i, keypoints[k]))
    q_ref = ref_body_quat[i, 0]
    c = _put3(out, i, c, quat_rotate_inv(q_ref, ref_body_lin_vel[i, 0]))
    c = _put3(out, i, c, quat_rotate_inv(q_ref, ref_body_ang_vel[i, 0]))
    if com_obs != 0:
        c = _put3(out, i, c, _in_heading(q_ref, ref_com[i], ref_body_pos[i, 0]))
        c = _put3(out, i, c, _in_heading(q_ref, ref_cop[i], ref_body_pos[i, 0]))
    return c


@wp.kernel
def actor_obs_kernel(
    qpos: wp.array2d(dtype=float),
    qvel: wp.array2d(dtype=float),
    xpos: wp.array2d(dtype=wp.vec3),
    xquat: wp.array2d(dtype=wp.quat),
    body_lin_vel: wp.array2d(dtype=wp.vec3),
    body_ang_vel: wp.array2d(dtype=wp.vec3),
    last_action: wp.array2d(dtype=float),
    default_joint_pos: wp.array2d(dtype=float),
    ref_joint_pos: wp.array2d(dtype=float),
    ref_joint_vel: wp.array2d(dtype=float),
    ref_body_pos: wp.array2d(dtype=wp.vec3),
    ref_body_quat: wp.array2d(dtype=wp.quat),
    ref_body_lin_vel: wp.array2d(dtype=wp.vec3),
    ref_body_ang_vel: wp.array2d(dtype=wp.vec3),
    ref_com: wp.array(dtype=wp.vec3),
    ref_cop: wp.array(dtype=wp.vec3),
    keypoints: wp.array(dtype=int),
    anchor: int,
    robot_side: int,
    com_obs: int,
    noise_scale: wp.array(dtype=float),
    noise_on: int,
    seed: int,
    step: wp.array(dtype=wp.int32),
    out: wp.array2d(dtype=float),
):
    """One world per thread: actor row (robot_side: ROBOT_ACTOR_LAYOUT; com_obs 0: no CoM terms), plus
    U[−a, a] noise per column."""
    i = wp.tid()
    d = _write_actor_terms(
        i, qpos, qvel, xpos, xquat, body_lin_vel, body_ang_vel, last_action, default_joint_pos,
        ref_joint_pos, ref_joint_vel, ref_body_pos, ref_body_quat, ref_body_lin_vel, ref_body_ang_vel,
        ref_com, ref_cop, keypoints, anchor, robot_side, com_obs, out,
    )  # fmt: skip
    if noise_on != 0:
        state = wp.rand_init(wp.randi(wp.rand_init(seed, step[0])), i)  # a stream per (step, world)
        for c in range(d):
            a = noise_scale[c]
            if a > 0.0:
                out[i, c] = out[i, c] + wp.randf(state, -a, a)


@wp.kernel
def critic_obs_kernel(
    qpos: wp.array2d(dtype=float),
    qvel: wp.array2d(dtype=float),
    xpos: wp.array2d(dtype=wp.vec3),
    xquat: wp.array2d(dtype=wp.quat),
    body_lin_vel: wp.array2d(dtype=wp.vec3),
    body_ang_vel: wp.array2d(dtype=wp.vec3),
    last_action: wp.array2d(dtype=float),
    default_joint_pos: wp.array2d(dtype=float),
    ref_joint_pos: wp.array2d(dtype=float),
    ref_joint_vel: wp.array2d(dtype=float),
    ref_body_pos: wp.array2d(dtype=wp.vec3),
    ref_body_quat: wp.array2d(dtype=wp.quat),
    ref_body_lin_vel: wp.array2d(dtype=wp.vec3),
    ref_body_ang_vel: wp.array2d(dtype=wp.vec3),
    ref_com: wp.array(dtype=wp.vec3),
    ref_cop: wp.array(dtype=wp.vec3),
    keypoints: wp.array(dtype=int),
    anchor: int,
    com_obs: int,
    com: wp.array(dtype=wp.vec3),
    cop: wp.array(dtype=wp.vec3),
    contact: wp.array2d(dtype=float),
    ref_contact: wp.array2d(dtype=float),
    tracked: wp.array(dtype=int),
    out: wp.array2d(dtype=float),
):
    """One world per thread: CRITIC_LAYOUT row (noise-free; always the full actor terms: privileged;
    com_obs 0: critic_layout(False), without the CoM terms)."""
    i = wp.tid()
    c = _write_actor_terms(
        i, qpos, qvel, xpos, xquat, body_lin_vel, body_ang_vel, last_action, default_joint_pos,
        ref_joint_pos, ref_joint_vel, ref_body_pos, ref_body_quat, ref_body_lin_vel, ref_body_ang_vel,
        ref_com, ref_cop, keypoints, anchor, 0, com_obs, out,
    )  # fmt: skip
    out[i, c] = contact[i, 0]
    out[i, c + 1] = contact[i, 1]
    c += 2
    q_root = xquat[i, 1]
    p_root = xpos[i, 1]
    if com_obs != 0:
        c = _put3(out, i, c, _in_heading(q_root, com[i], p_root))
        c = _put3(out, i, c, _in_heading(q_root, cop[i], p_root))
    q_root_inv = quat_conj(q_root)
    nt = tracked.shape[0]
    for k in range(nt):
        b = tracked[k] + 1
        _put3(out, i, c + 3 * k, quat_rotate_inv(q_root, xpos[i, b] - p_root))
        _put6d(out, i, c + 3 * nt + 6 * k, quat_mul(q_root_inv, xquat[i, b]))
        _put3(
            out,
            i,
            c + 9 * nt + 3 * k,
            _keypoint_diff(xpos, xquat, ref_body_pos, ref_body_quat, i, tracked[k]),
        )
    c += 12 * nt
    out[i, c] = ref_contact[i, 0]
    out[i, c + 1] = ref_contact[i, 1]


# ------------------------------------------------------------------------------------ launcher
class ObservationWriter:
    """Writes actor/critic rows in place into preallocated (N, D) float32 Warp arrays.

    ``out`` arrays alias the policy's torch buffers (``wp.from_torch(t)`` once at setup).
    """

    def __init__(
        self,
        inputs: ObsInputs,
        noise: ObsNoiseConfig | None = None,
        seed: int = 0,
        actor_obs: str = "full",
        com_obs: bool = True,
    ):
        self.inputs = inputs
        self.actor_layout = actor_layout(actor_obs, com_obs)
        self.critic_layout = critic_layout(com_obs)
        self.robot_side = int(actor_obs == "robot")
        self.com_obs = int(com_obs)
        self.noise_cfg = noise or ObsNoiseConfig()
        self.seed = int(seed)
        self.num_worlds = inputs.qpos.shape[0]
        dev = inputs.qpos.device
        self.keypoints = wp.array(robot.body_indices(robot.ACTOR_KEYPOINT_BODIES), dtype=int, device=dev)
        self.tracked = wp.array(robot.body_indices(robot.TRACKED_BODIES), dtype=int, device=dev)
        self.anchor = robot.body_index(robot.ANCHOR_BODY)
        self.noise_scale = wp.array(self.noise_cfg.scale_vector(self.actor_layout), dtype=float, device=dev)
        self.actor_dim = layout_dim(self.actor_layout)
        self.critic_dim = layout_dim(self.critic_layout)

    def _common(self) -> list:
        x = self.inputs
        return [
            x.qpos, x.qvel, x.xpos, x.xquat, x.body_lin_vel, x.body_ang_vel, x.last_action,
            x.default_joint_pos, x.ref_joint_pos, x.ref_joint_vel, x.ref_body_pos, x.ref_body_quat,
            x.ref_body_lin_vel, x.ref_body_ang_vel, x.ref_com, x.ref_cop, self.keypoints, self.anchor,
        ]  # fmt: skip

    def _check(self, out: wp.array, dim: int) -> None:
        if out.shape != (self.num_worlds, dim):
            raise ValueError(f"out must have shape ({self.num_worlds}, {dim}), got {out.shape}")

    def write_actor(self, out: wp.array, step: wp.array | int, noise: bool = True) -> None:
        """Actor rows; ``step`` (env step counter) selects the noise draw, ``noise=False`` for eval.

        ``step``: a (1,) int32 device array (``randomization.make_counter``; the env's step counter,
        read on the device, so the launch can be graph-captured) or a Python int (eager use only:
        copied into a fresh array, masked to 31 bits).
        """
        self._check(out, self.actor_dim)
        if not isinstance(step, wp.array):
            step = make_counter(out.device, step)
        wp.launch(
            actor_obs_kernel,
            dim=self.num_worlds,
            inputs=[
                *self._common(),
                self.robot_side,
                self.com_obs,
                self.noise_scale,
                int(noise),
                self.seed,
                step,
            ],
            outputs=[out],
            device=out.device,
        )

    def write_critic(self, out: wp.array) -> None:
        """Privileged critic rows (noise-free)."""
        self._check(out, self.critic_dim)
        x = self.inputs
        wp.launch(
            critic_obs_kernel,
            dim=self.num_worlds,
            inputs=[*self._common(), self.com_obs, x.com, x.cop, x.contact, x.ref_contact, self.tracked],
            outputs=[out],
            device=out.device,
        )
