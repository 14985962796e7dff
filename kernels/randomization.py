"""Domain randomisation (FAST Table "Domain randomization", BeyondMimic's ranges) and reset-state noise.

Per-world model fields written for the worlds of a reset mask (mujoco-warp model with
``batch_sizes`` for RANDOMISED_MODEL_FIELDS; call ``BatchedSim.set_const()`` after a CoM change):

* foot friction: MuJoCo has a single Coulomb coefficient per contact (its soft, regularised
  contacts have no separate stiction regime), so static μ_s ~ U[0.3, 1.6] and dynamic
  μ_d ~ U[0.3, 1.2] cannot both act. Default ``friction_mode="min"``: both are drawn and
  μ = min(μ_s, μ_d) goes to ``geom_friction[w, g][0]`` of every foot geom (one value per world):
  never more grip than either regime allows (real materials have μ_d ≤ μ_s), and MuJoCo's
  creeping contacts behave like sliding friction. ``"static"``/``"dynamic"`` use one draw only.
  Foot geoms have priority 1 over the floor, so their friction and solref decide the contact.
* restitution e ~ U[0, 0.5] → damping ratio of the foot ``geom_solref[w, g] = (timeconst, ζ)``
  from the mass-spring-damper bounce e = exp(−ζπ/√(1−ζ²)): ζ = −ln e / √(π² + ln² e), e = 0 → ζ = 1;
  the time constant is kept.
* default joint positions θ⁰ + Δθ, Δθ ~ U[−0.01, 0.01] (per-world array used by actions and
  observations: encoder bias).
* torso_link CoM offset (Δx, Δy, Δz) → ``body_ipos[w, torso] = nominal + Δ``.

Pushes: per-world countdown timers armed with U[1, 3] s; on expiry the root velocity gets a
world-frame kick Δv, Δω added (qvel[0:3] world linear; qvel[3:6] is body-frame angular, so
Δω is rotated by R(q_root)ᵀ) and the timer is re-armed.

Reset state (reference state initialisation): root pose and velocity from the reference pelvis
with uniform noise (position in world, orientation q = q(roll, pitch, yaw) ⊗ q_ref with the
extrinsic-XYZ Euler convention, velocities in world), joints = reference + U noise, clamped to the
joint range; joint velocities from the reference.

Random streams: ``rand_init(randi(rand_init(seed + salt·1000003, counter)), world)``, with a
per-call counter, so draws are reproducible, differ per call and per world, and per kernel. The
counter lives on the device (``DomainRandomizer.calls``, a (1,) int32 array): every launcher first
runs ``advance_counter`` (one thread, counter + 1 mod 2³¹) and its kernel reads ``counter[0]``, so
the launch arguments never change and a captured CUDA graph draws fresh numbers at every replay.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import warp as wp

from fast_warp import robot
from fast_warp.kernels.quat import quat_mul, quat_normalize, quat_rotate_inv

Range = tuple[float, float]
Range3 = tuple[Range, Range, Range]
FRICTION_MODES = {"min": 0, "static": 1, "dynamic": 2}


@dataclass
class RandomizationConfig:
    """Domain-randomization ranges: friction, restitution, joint offsets, torso CoM, pushes, reset noise.

    Each range is a (low, high) uniform interval (per axis for ``Range3``); units in the field comments.
    """

    static_friction: Range = (0.3, 1.6)
    dynamic_friction: Range = (0.3, 1.2)
    friction_mode: str = "min"  # "min" | "static" | "dynamic", see module docstring
    restitution: Range = (0.0, 0.5)
    default_joint_offset: Range = (-0.01, 0.01)  # rad
    torso_com_offset: Range3 = ((-0.025, 0.025), (-0.05, 0.05), (-0.05, 0.05))  # m, torso frame
    pushes: bool = True
    push_interval_s: Range = (1.0, 3.0)
    push_lin_vel: Range3 = ((-0.5, 0.5), (-0.5, 0.5), (-0.2, 0.2))  # m/s, world
    push_ang_vel: Range3 = ((-0.52, 0.52), (-0.52, 0.52), (-0.78, 0.78))  # rad/s, world
    reset_pos: Range3 = ((-0.05, 0.05), (-0.05, 0.05), (-0.01, 0.01))  # m, world
    reset_rpy: Range3 = ((-0.1, 0.1), (-0.1, 0.1), (-0.2, 0.2))  # rad
    reset_lin_vel: Range3 = ((-0.5, 0.5), (-0.5, 0.5), (-0.2, 0.2))  # m/s, world
    reset_ang_vel: Range3 = ((-0.52, 0.52), (-0.52, 0.52), (-0.78, 0.78))  # rad/s, world
    reset_joint_pos: Range = (-0.1, 0.1)  # rad
    # ms between the policy step's start and its PD target acting, per world at reset (multiples of the
    # physics timestep, at most one policy step); not in the paper's table: (0, 0) = off
    action_delay_ms: Range = (0.0, 0.0)
    seed: int = 0


def restitution_to_damping_ratio(e: np.ndarray | float) -> np.ndarray:
    """Host float64 version of the e → ζ map (ζ = 1 at e = 0)."""
    e = np.asarray(e, dtype=np.float64)
    ln = np.log(np.where(e > 0, e, 1.0))
    return np.where(e > 0, -ln / np.sqrt(math.pi**2 + ln**2), 1.0)


# ------------------------------------------------------------------------------------ device counters
COUNTER_MAX = wp.constant(0x7FFFFFFF)  # counters run 1, 2, …, 2³¹ − 1, 0, 1, … (ints masked to 31 bits)


@wp.kernel
def advance_counter_kernel(counter: wp.array(dtype=wp.int32)):
    """One thread: counter[0] ← (counter[0] + 1) mod 2³¹."""
    c = counter[0]
    if c >= COUNTER_MAX:
        counter[0] = 0
    else:
        counter[0] = c + 1


def make_counter(device: str | wp.context.Device | None = None, value: int = 0) -> wp.array:
    """A (1,) int32 device counter for random streams (``value`` masked to 31 bits)."""
    return wp.array([int(value) & COUNTER_MAX], dtype=wp.int32, device=device)


def advance_counter(counter: wp.array) -> None:
    """counter[0] += 1 (mod 2³¹) on the device: no host state, so it can be graph-captured."""
    wp.launch(advance_counter_kernel, dim=1, inputs=[counter], device=counter.device)


# ------------------------------------------------------------------------------------ device helpers
@wp.func
def world_rng(seed: int, salt: int, counter: int, i: int) -> wp.uint32:
    """RNG state for world i at call ``counter`` of the kernel stream ``salt``."""
    return wp.rand_init(wp.randi(wp.rand_init(seed + salt * 1000003, counter)), i)


@wp.func
def damping_ratio(e: float) -> float:
    """ζ of restitution e for a linear mass-spring-damper contact (e ≤ 0 → 1)."""
    if e <= 1.0e-30:
        return 1.0
    ln = wp.log(e)
    return -ln / wp.sqrt(wp.pi * wp.pi + ln * ln)


@wp.func
def quat_from_rpy(roll: float, pitch: float, yaw: float) -> wp.quat:
    """The wxyz quaternion of extrinsic X-Y-Z Euler angles: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr = wp.cos(0.5 * roll)
    sr = wp.sin(0.5 * roll)
    cp = wp.cos(0.5 * pitch)
    sp = wp.sin(0.5 * pitch)
    cy = wp.cos(0.5 * yaw)
    sy = wp.sin(0.5 * yaw)
    return wp.quat(
        cy * cr * cp + sy * sr * sp,
        cy * sr * cp - sy * cr * sp,
        cy * cr * sp + sy * sr * cp,
        sy * cr * cp - cy * sr * sp,
    )


@wp.func
def _rand3(seed: int, lo: wp.vec3, hi: wp.vec3) -> wp.vec3:
    """Uniform vector in the box [lo, hi] from a fresh stream seeded by ``seed``."""
    s = wp.rand_init(seed)
    x = wp.randf(s, lo[0], hi[0])
    y = wp.randf(s, lo[1], hi[1])
    z = wp.randf(s, lo[2], hi[2])
    return wp.vec3(x, y, z)


# ------------------------------------------------------------------------------------ kernels
@wp.kernel
def contact_kernel(
    mask: wp.array(dtype=wp.bool),
    seed: int,
    counter: wp.array(dtype=wp.int32),
    foot_geoms: wp.array(dtype=int),
    mu_s: wp.vec2,
    mu_d: wp.vec2,
    mode: int,
    restitution: wp.vec2,
    geom_friction: wp.array2d(dtype=wp.vec3),
    geom_solref: wp.array2d(dtype=wp.vec2),
):
    """Per world in mask: one friction coefficient and one damping ratio for all foot geoms."""
    w = wp.tid()
    if not mask[w]:
        return
    st = world_rng(seed, 1, counter[0], w)
    a = wp.randf(st, mu_s[0], mu_s[1])
    b = wp.randf(st, mu_d[0], mu_d[1])
    e = wp.randf(st, restitution[0], restitution[1])
    mu = wp.min(a, b)
    if mode == 1:
        mu = a
    elif mode == 2:
        mu = b
    zeta = damping_ratio(e)
    for k in range(foot_geoms.shape[0]):
        g = foot_geoms[k]
        f = geom_friction[w, g]
        geom_friction[w, g] = wp.vec3(mu, f[1], f[2])
        geom_solref[w, g] = wp.vec2(geom_solref[w, g][0], zeta)


@wp.kernel
def com_offset_kernel(
    mask: wp.array(dtype=wp.bool),
    seed: int,
    counter: wp.array(dtype=wp.int32),
    body: int,
    nominal: wp.vec3,
    lo: wp.vec3,
    hi: wp.vec3,
    body_ipos: wp.array2d(dtype=wp.vec3),
):
    """Per world in mask: body_ipos[w, body] = nominal + U[lo, hi] (MuJoCo body id, body frame)."""
    w = wp.tid()
    if not mask[w]:
        return
    st = world_rng(seed, 2, counter[0], w)
    body_ipos[w, body] = nominal + _rand3(wp.randi(st), lo, hi)


@wp.kernel
def joint_offset_kernel(
    mask: wp.array(dtype=wp.bool),
    seed: int,
    counter: wp.array(dtype=wp.int32),
    nominal: wp.array(dtype=float),
    lo: float,
    hi: float,
    default_joint_pos: wp.array2d(dtype=float),
):
    """Per world in mask: default_joint_pos[w, :] = nominal + U[lo, hi] per joint."""
    w = wp.tid()
    if not mask[w]:
        return
    st = world_rng(seed, 3, counter[0], w)
    for j in range(nominal.shape[0]):
        default_joint_pos[w, j] = nominal[j] + wp.randf(st, lo, hi)


@wp.kernel
def arm_push_kernel(
    mask: wp.array(dtype=wp.bool),
    seed: int,
    counter: wp.array(dtype=wp.int32),
    interval: wp.vec2,
    timer: wp.array(dtype=float),
):
    """Per world in mask: timer = U[interval] s."""
    w = wp.tid()
    if not mask[w]:
        return
    st = world_rng(seed, 4, counter[0], w)
    timer[w] = wp.randf(st, interval[0], interval[1])


@wp.kernel
def push_kernel(
    seed: int,
    counter: wp.array(dtype=wp.int32),
    dt: float,
    interval: wp.vec2,
    lin_lo: wp.vec3,
    lin_hi: wp.vec3,
    ang_lo: wp.vec3,
    ang_hi: wp.vec3,
    qpos: wp.array2d(dtype=float),
    timer: wp.array(dtype=float),
    qvel: wp.array2d(dtype=float),
    pushed: wp.array(dtype=wp.int32),
):
    """Per world: count down by dt; on expiry add a world-frame velocity kick and re-arm."""
    w = wp.tid()
    t = timer[w] - dt
    pushed[w] = 0
    if t > 0.0:
        timer[w] = t
        return
    st = world_rng(seed, 5, counter[0], w)
    dv = _rand3(wp.randi(st), lin_lo, lin_hi)
    dw = _rand3(wp.randi(st), ang_lo, ang_hi)
    timer[w] = t + wp.randf(st, interval[0], interval[1])
    q = quat_normalize(wp.quat(qpos[w, 3], qpos[w, 4], qpos[w, 5], qpos[w, 6]))
    dw_body = quat_rotate_inv(q, dw)
    for k in range(3):
        qvel[w, k] = qvel[w, k] + dv[k]
        qvel[w, 3 + k] = qvel[w, 3 + k] + dw_body[k]
    pushed[w] = 1


@wp.kernel
def reset_state_kernel(
    mask: wp.array(dtype=wp.bool),
    seed: int,
    counter: wp.array(dtype=wp.int32),
    pos_lo: wp.vec3,
    pos_hi: wp.vec3,
    rpy_lo: wp.vec3,
    rpy_hi: wp.vec3,
    lin_lo: wp.vec3,
    lin_hi: wp.vec3,
    ang_lo: wp.vec3,
    ang_hi: wp.vec3,
    joint_lo: float,
    joint_hi: float,
    ref_body_pos: wp.array2d(dtype=wp.vec3),
    ref_body_quat: wp.array2d(dtype=wp.quat),
    ref_body_lin_vel: wp.array2d(dtype=wp.vec3),
    ref_body_ang_vel: wp.array2d(dtype=wp.vec3),
    ref_joint_pos: wp.array2d(dtype=float),
    ref_joint_vel: wp.array2d(dtype=float),
    joint_range: wp.array(dtype=wp.vec2),
    qpos: wp.array2d(dtype=float),
    qvel: wp.array2d(dtype=float),
):
    """Per world in mask: qpos/qvel rows from the reference pelvis and joints plus uniform noise."""
    w = wp.tid()
    if not mask[w]:
        return
    st = world_rng(seed, 6, counter[0], w)
    dp = _rand3(wp.randi(st), pos_lo, pos_hi)
    rpy = _rand3(wp.randi(st), rpy_lo, rpy_hi)
    dv = _rand3(wp.randi(st), lin_lo, lin_hi)
    dw = _rand3(wp.randi(st), ang_lo, ang_hi)
    p = ref_body_pos[w, 0] + dp
    q = quat_normalize(quat_mul(quat_from_rpy(rpy[0], rpy[1], rpy[2]), ref_body_quat[w, 0]))
    v = ref_body_lin_vel[w, 0] + dv
    om = quat_rotate_inv(q, ref_body_ang_vel[w, 0] + dw)  # free joint: body-frame angular velocity
    for k in range(3):
        qpos[w, k] = p[k]
        qvel[w, k] = v[k]
        qvel[w, 3 + k] = om[k]
    for k in range(4):
        qpos[w, 3 + k] = q[k]
    for j in range(ref_joint_pos.shape[1]):
        r = joint_range[j]
        qpos[w, 7 + j] = wp.clamp(ref_joint_pos[w, j] + wp.randf(st, joint_lo, joint_hi), r[0], r[1])
        qvel[w, 6 + j] = ref_joint_vel[w, j]


# ------------------------------------------------------------------------------------ launcher
def _v2(r: Range) -> wp.vec2:
    return wp.vec2(float(r[0]), float(r[1]))


def _lo_hi(r: Range3) -> tuple[wp.vec3, wp.vec3]:
    return wp.vec3(*(float(a) for a, _ in r)), wp.vec3(*(float(b) for _, b in r))


class DomainRandomizer:
    """Launchers for the randomisation kernels of ``num_worlds`` worlds (all outputs in place).

    ``foot_geoms``: MuJoCo geom ids of the feet (``scene.geom_ids(mjm, FOOT_GEOM_RE)``);
    ``nominal_torso_ipos``: ``mjm.body_ipos[torso id]``; ``joint_range`` (29, 2) rad (``mjm.jnt_range[1:]``).
    Masks are (N,) ``wp.bool`` arrays (``wp.from_torch`` of a torch.bool tensor).
    """

    def __init__(
        self,
        num_worlds: int,
        foot_geoms: np.ndarray,
        nominal_torso_ipos: np.ndarray,
        joint_range: np.ndarray,
        cfg: RandomizationConfig | None = None,
        device: str | wp.context.Device | None = None,
    ):
        self.cfg = cfg = cfg or RandomizationConfig()
        if cfg.friction_mode not in FRICTION_MODES:
            raise ValueError(
                f"friction_mode must be one of {sorted(FRICTION_MODES)}, got {cfg.friction_mode!r}"
            )
        self.device = d = wp.get_device(device)
        self.num_worlds = int(num_worlds)
        self.foot_geoms = wp.array(np.asarray(foot_geoms, np.int32), dtype=int, device=d)
        self.torso_body = robot.body_index(robot.ANCHOR_BODY) + 1  # MuJoCo body id of torso_link
        self.nominal_torso_ipos = wp.vec3(*(float(x) for x in nominal_torso_ipos))
        self.nominal_joint_pos = wp.array(robot.DEFAULT_JOINT_POS.astype(np.float32), dtype=float, device=d)
        self.joint_range = wp.array(np.asarray(joint_range, np.float32), dtype=wp.vec2, device=d)
        self.push_timer = wp.zeros(self.num_worlds, dtype=float, device=d)
        self.pushed = wp.zeros(self.num_worlds, dtype=wp.int32, device=d)  # 1 where pushed this step
        self.calls = make_counter(d)  # device launch counter of the random streams (module docstring)

    def _next(self) -> wp.array:
        """Advance the device counter (one launch) and return it for the kernel that follows."""
        advance_counter(self.calls)
        return self.calls

    def _launch(self, kernel, inputs: list, outputs: list) -> None:
        wp.launch(kernel, dim=self.num_worlds, inputs=inputs, outputs=outputs, device=self.device)

    def randomize_contacts(self, mask: wp.array, geom_friction: wp.array, geom_solref: wp.array) -> None:
        """Foot friction and restitution of masked worlds: (nworld, ngeom) vec3 / vec2 model fields."""
        c = self.cfg
        ins = [mask, c.seed, self._next(), self.foot_geoms, _v2(c.static_friction), _v2(c.dynamic_friction),
               FRICTION_MODES[c.friction_mode], _v2(c.restitution)]  # fmt: skip
        self._launch(contact_kernel, ins, [geom_friction, geom_solref])

    def randomize_com(self, mask: wp.array, body_ipos: wp.array) -> None:
        """Torso CoM offset of masked worlds into body_ipos (nworld, nbody) vec3; then call set_const."""
        lo, hi = _lo_hi(self.cfg.torso_com_offset)
        ins = [mask, self.cfg.seed, self._next(), self.torso_body, self.nominal_torso_ipos, lo, hi]
        self._launch(com_offset_kernel, ins, [body_ipos])

    def randomize_default_joint_pos(self, mask: wp.array, default_joint_pos: wp.array) -> None:
        """Per-world default pose (N, 29) float32 = robot.DEFAULT_JOINT_POS + U offsets, masked rows."""
        lo, hi = self.cfg.default_joint_offset
        ins = [mask, self.cfg.seed, self._next(), self.nominal_joint_pos, float(lo), float(hi)]
        self._launch(joint_offset_kernel, ins, [default_joint_pos])

    def arm_pushes(self, mask: wp.array) -> None:
        """(Re)start the push countdown of masked worlds (call at reset)."""
        ins = [mask, self.cfg.seed, self._next(), _v2(self.cfg.push_interval_s)]
        self._launch(arm_push_kernel, ins, [self.push_timer])

    def push(self, qpos: wp.array, qvel: wp.array, dt: float) -> None:
        """Advance timers by dt (s) and kick the root of expired worlds; ``self.pushed`` flags them."""
        if not self.cfg.pushes:
            self.pushed.zero_()
            return
        c = self.cfg
        (llo, lhi), (alo, ahi) = _lo_hi(c.push_lin_vel), _lo_hi(c.push_ang_vel)
        ins = [
            c.seed,
            self._next(),
            float(dt),
            _v2(c.push_interval_s),
            llo,
            lhi,
            alo,
            ahi,
            qpos,
            self.push_timer,
        ]
        self._launch(push_kernel, ins, [qvel, self.pushed])

    def reset_state(
        self,
        mask: wp.array,
        ref_body_pos: wp.array,
        ref_body_quat: wp.array,
        ref_body_lin_vel: wp.array,
        ref_body_ang_vel: wp.array,
        ref_joint_pos: wp.array,
        ref_joint_vel: wp.array,
        qpos: wp.array,
        qvel: wp.array,
        noise: bool = True,
    ) -> None:
        """Write qpos (N, 36)/qvel (N, 35) rows of masked worlds from the reference state (N, 30)/(N, 29)."""
        c = self.cfg
        z = ((0.0, 0.0),) * 3
        pos, rpy, lin, ang = (
            r if noise else z for r in (c.reset_pos, c.reset_rpy, c.reset_lin_vel, c.reset_ang_vel)
        )
        jlo, jhi = c.reset_joint_pos if noise else (0.0, 0.0)
        ins = [mask, c.seed, self._next(), *_lo_hi(pos), *_lo_hi(rpy), *_lo_hi(lin), *_lo_hi(ang), float(jlo),
               float(jhi), ref_body_pos, ref_body_quat, ref_body_lin_vel, ref_body_ang_vel, ref_joint_pos,
               ref_joint_vel, self.joint_range]  # fmt: skip
        self._launch(reset_state_kernel, ins, [qpos, qvel])
