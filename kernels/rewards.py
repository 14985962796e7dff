"""The FAST reward (paper appendix, reward table) with the CoM-aware adaptive tracking weight.

Every term is declared once, as a row of ``REWARD_TABLE`` (name, default weight, σ, whether w_track
multiplies it, its docs line); ``REWARD_TERMS``, ``RewardConfig``'s ``w_*``/``sigma_*`` fields, the
kernel's ``T_*`` slots and the table of docs/rewards.md follow from it. One kernel per world evaluates
every term through a named ``@wp.func`` (``reward_<term>``) and writes
``terms[w, k] = weight_k · dt · value_k`` (``REWARD_TERMS`` order) and ``reward[w] = Σ_k terms[w, k]``.
Weights are scaled by the policy step ``dt`` (0.02 s) like rsl-rl/mjlab's reward manager
(``RewardConfig.scale_by_dt``), so the per-step sum is a rate-independent "reward per second · dt".

Tracking terms are exp(−mean squared error / σ²) over ``robot.TRACKED_BODIES`` (bodies) or all 29
joints. Body position/orientation compare against the anchor-relative targets
(``ReferenceState.body_pos_relative_w`` / ``body_quat_relative_w``); body velocities and the anchor
pose are global (world frame, reference with its origin offset). Orientation error is the rotation
angle ‖log(R_des Rᵀ)‖ (rad). The CoM-aware weight

    w_track = clip(exp(−max(0, d_ref − τ)/κ), w_min, 1),   d_ref = ‖CoM_ref,xy − CoP_ref,xy‖

multiplies the rows with ``w_track=True`` (joint position, body position and anchor position). The
robot-balance penalty acts on d = ‖CoM_xy − CoP_xy‖ of the robot (CoP from ``kernels.contacts``; in
flight the CoP is the CoM projection so d = 0). See docs/rewards.md for every formula and reading.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import mujoco
import numpy as np
import warp as wp

from fast_warp import robot
from fast_warp.kernels.quat import quat_conj, quat_log, quat_mul


@dataclass(frozen=True)
class RewardTerm:
    """One row of the reward table: the single declaration of a term (kernel slot, config, docs)."""

    name: str
    weight: float  # default weight before ×dt (RewardConfig.w_<name>)
    value: str  # formula of the value, docs/rewards.md (w_track prefix added from ``w_track``)
    notes: str  # frame / notes column of docs/rewards.md
    sigma: float | None = None  # Gaussian width (RewardConfig.sigma_<name>); None: not a Gaussian term
    sigma_unit: str = ""
    w_track: bool = False  # multiplied by the CoM-aware tracking weight


# Row order is the ``terms`` column order (logs, checkpoints' Episode_Reward/* and the torch twin).
REWARD_TABLE: tuple[RewardTerm, ...] = (
    RewardTerm("joint_pos", 1.0, "exp(−mean_j (q̂_j − q_j)² / σ²)", "joint space", 0.4, "rad", True),
    RewardTerm("body_pos", 1.0, "exp(−mean_b ‖p̂ʳᵉˡ_b − p_b‖² / σ²)", "anchor-relative targets (below)",
               0.3, "m", True),
    RewardTerm("body_ori", 1.0, "exp(−mean_b ‖log(R̂ʳᵉˡ_b R_bᵀ)‖² / σ²)", "rotation angle, anchor-relative",
               0.4, "rad"),
    RewardTerm("body_lin_vel", 1.0, "exp(−mean_b ‖v̂_b − v_b‖² / σ²)", "global", 1.0, "m/s"),
    RewardTerm("body_ang_vel", 1.0, "exp(−mean_b ‖ω̂_b − ω_b‖² / σ²)", "global", 3.14, "rad/s"),
    RewardTerm("anchor_pos", 0.5, "exp(−‖p̂_a − p_a‖² / σ²)", "global (reference + env origin)",
               0.3, "m", True),
    RewardTerm("anchor_ori", 0.5, "exp(−‖log(R̂_a R_aᵀ)‖² / σ²)", "global", 0.4, "rad"),
    RewardTerm("contact_mask", 1.0, "1 − ‖c_robot − c_ref‖₁ / 2",
               "2 feet; c_robot = foot–floor normal force > 5 N"),
    RewardTerm("action_rate", -0.1, "‖a_t − a_{t−1}‖²", "raw policy actions"),
    RewardTerm("undesired_contacts", -0.1, "#{b ∉ ℬ_ee : contact normal force on b > 1 N}",
               "floor and robot–robot contacts"),
    RewardTerm("balance", -2.0, "see below, on d = ‖CoM_xy − CoP_xy‖ (robot)", "margin 0.12 m, scale 0.08 m"),
    RewardTerm("termination", -1.0, "1[terminated] (failures only, not time-outs)",
               "from `TerminationChecker`"),
    RewardTerm("joint_limits", -10.0, "Σ_j max(l_j − θ_j, 0) + max(θ_j − u_j, 0)",
               "soft limits: 0.9 of each range about its middle"),
)  # fmt: skip
REWARD_TERMS: tuple[str, ...] = tuple(t.name for t in REWARD_TABLE)
NUM_TERMS = len(REWARD_TERMS)

# Kernel slots: Warp needs compile-time ints; checked against REWARD_TABLE just below.
T_JOINT_POS = wp.constant(0)
T_BODY_POS = wp.constant(1)
T_BODY_ORI = wp.constant(2)
T_BODY_LIN_VEL = wp.constant(3)
T_BODY_ANG_VEL = wp.constant(4)
T_ANCHOR_POS = wp.constant(5)
T_ANCHOR_ORI = wp.constant(6)
T_CONTACT_MASK = wp.constant(7)
T_ACTION_RATE = wp.constant(8)
T_UNDESIRED_CONTACTS = wp.constant(9)
T_BALANCE = wp.constant(10)
T_TERMINATION = wp.constant(11)
T_JOINT_LIMITS = wp.constant(12)
_slots = {k: v for k, v in globals().items() if k.startswith("T_")}
if _slots != {f"T_{n.upper()}": i for i, n in enumerate(REWARD_TERMS)}:
    raise AssertionError(f"T_* slot constants out of step with REWARD_TABLE: {_slots}")
del _slots

BALANCE_SHAPES: tuple[str, ...] = ("gaussian", "exp", "paper")  # see balance_penalty
vec_terms = wp.types.vector(length=NUM_TERMS, dtype=wp.float32)


def _term_fields(cls: type) -> type:
    """Add ``w_<term>`` (every row) and ``sigma_<term>`` (Gaussian rows) fields, defaults from the table,
    ahead of the class's own fields (field order = flag order in --help)."""
    ann: dict[str, str] = {}
    for t in REWARD_TABLE:
        ann[f"w_{t.name}"] = "float"
        setattr(cls, f"w_{t.name}", field(default=t.weight, metadata={"help": f"weight of {t.name} (×dt)"}))
    for t in REWARD_TABLE:
        if t.sigma is not None:
            ann[f"sigma_{t.name}"] = "float"
            help_ = f"Gaussian width σ of {t.name}, {t.sigma_unit}"
            setattr(cls, f"sigma_{t.name}", field(default=t.sigma, metadata={"help": help_}))
    cls.__annotations__ = {**ann, **cls.__annotations__}
    return cls


@dataclass
@_term_fields
class RewardConfig:
    """Weights (before ×dt), Gaussian widths σ and CoM-aware parameters. Units: m, rad, m/s, rad/s.

    ``w_<term>`` for every ``REWARD_TABLE`` row and ``sigma_<term>`` for its Gaussian rows are fields
    too (``w_joint_pos``, ``sigma_joint_pos``, ...), with the table's values as defaults.
    """

    balance_margin: float = 0.12  # m, CoM–CoP distance tolerated without penalty
    balance_scale: float = 0.08  # m
    balance_shape: str = "gaussian"  # "gaussian", "exp" or "paper" (BALANCE_SHAPES; see balance_penalty)

    com_aware: bool = True  # False: w_track = 1 and no balance penalty (ablation)
    # τ, κ: from the reference CoM–CoP distance d of the real training corpus (g1moves_train: median
    # 0.136 m, p90 0.243 m, p99 0.336 m). τ ≈ p90, so ~10 % of frames are down-weighted; κ halves the
    # weight ~7 cm further out (w = 0.42 at p99). docs/rewards.md.
    track_tau: float = 0.25  # m, reference CoM–CoP distance where down-weighting starts
    track_kappa: float = 0.10  # m, decay length
    track_w_min: float = 0.2

    soft_limit_factor: float = 0.9  # soft joint limits: this fraction of each range, about its middle
    dt: float = 0.02  # s, policy step
    scale_by_dt: bool = True

    def weights(self) -> np.ndarray:
        """(NUM_TERMS,) effective weights in REWARD_TERMS order (×dt, balance 0 when not com_aware)."""
        w = np.array([getattr(self, f"w_{t}") for t in REWARD_TERMS], dtype=np.float64)
        if not self.com_aware:
            w[T_BALANCE] = 0.0
        return w * (self.dt if self.scale_by_dt else 1.0)


@wp.struct
class RewardParams:
    """Device-side reward parameters (built from ``RewardConfig``): per-term weights and sigmas, balance and
    tracking-gate constants.
    """

    weights: vec_terms
    sigmas: vec_terms  # Gaussian widths in term slots (0 for the other terms)
    w_track_mask: vec_terms  # 1 where w_track multiplies the term
    balance_margin: float
    balance_scale: float
    balance_shape: int
    com_aware: int
    track_tau: float
    track_kappa: float
    track_w_min: float


def reward_params(cfg: RewardConfig) -> RewardParams:
    """Pack a RewardConfig into the kernel's parameter struct."""
    if cfg.balance_shape not in BALANCE_SHAPES:
        raise ValueError(f"balance_shape must be one of {BALANCE_SHAPES}, got {cfg.balance_shape!r}")
    p = RewardParams()
    p.weights = vec_terms(*cfg.weights().tolist())
    p.sigmas = vec_terms(
        *[0.0 if t.sigma is None else float(getattr(cfg, f"sigma_{t.name}")) for t in REWARD_TABLE]
    )
    p.w_track_mask = vec_terms(*[float(t.w_track) for t in REWARD_TABLE])
    p.balance_margin, p.balance_scale = float(cfg.balance_margin), float(cfg.balance_scale)
    p.balance_shape = BALANCE_SHAPES.index(cfg.balance_shape)
    p.com_aware = int(cfg.com_aware)
    p.track_tau, p.track_kappa = float(cfg.track_tau), float(cfg.track_kappa)
    p.track_w_min = float(cfg.track_w_min)
    return p


def terms_markdown_table() -> str:
    """The reward-term table of docs/rewards.md, rendered from REWARD_TABLE (a test keeps them equal)."""

    def num(x: float) -> str:
        return f"{x:g}" if x != int(x) else f"{x:.1f}"

    rows = ["| name | value | weight | σ | frame / notes |", "|---|---|---|---|---|"]
    for t in REWARD_TABLE:
        value = ("w_track · " if t.w_track else "") + t.value
        sigma = "–" if t.sigma is None else f"{num(t.sigma)} {t.sigma_unit}"
        rows.append(f"| {t.name} | {value} | {num(t.weight).replace('-', '−')} | {sigma} | {t.notes} |")
    return "\n".join(rows)


def soft_joint_limits(mjm: mujoco.MjModel, factor: float = 0.9) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) (29,) rad: each hinge range shrunk to ``factor`` of its width about its middle."""
    rng = np.asarray(mjm.jnt_range[1:], dtype=np.float64)  # joint 0 is the free joint
    mid, half = rng.mean(1), 0.5 * (rng[:, 1] - rng[:, 0]) * factor
    return mid - half, mid + half


# ------------------------------------------------------------------------------------------- helpers
@wp.func
def gaussian(err_sq: float, sigma: float) -> float:
    """Tracking kernel exp(−err²/σ²) in (0, 1]."""
    return wp.exp(-err_sq / (sigma * sigma))


@wp.func
def horizontal_distance(a: wp.vec3, b: wp.vec3) -> float:
    """Distance (m) between ``a`` and ``b`` in the xy plane."""
    dx = a[0] - b[0]
    dy = a[1] - b[1]
    return wp.sqrt(dx * dx + dy * dy)


@wp.func
def com_aware_tracking_weight(ref_com: wp.vec3, ref_cop: wp.vec3, p: RewardParams) -> float:
    """w_track = clip(exp(−max(0, d_ref − τ)/κ), w_min, 1); 1 when not com_aware."""
    if p.com_aware == 0:
        return 1.0
    d = horizontal_distance(ref_com, ref_cop)
    return wp.clamp(wp.exp(-wp.max(d - p.track_tau, 0.0) / p.track_kappa), p.track_w_min, 1.0)


# ------------------------------------------------------------------------------------------- terms
@wp.func
def reward_joint_pos(
    qpos: wp.array2d(dtype=float), ref_joint_pos: wp.array2d(dtype=float), w: int, sigma: float
) -> float:
    """exp(−mean_j (q̂_j − q_j)² / σ²) over all 29 joints (qpos[:, 7:])."""
    nj = ref_joint_pos.shape[1]
    e = wp.float32(0.0)
    for j in range(nj):
        d = ref_joint_pos[w, j] - qpos[w, 7 + j]
        e += d * d
    return gaussian(e / float(nj), sigma)


@wp.func
def reward_body_pos(
    xpos: wp.array2d(dtype=wp.vec3),
    ref_pos_rel: wp.array2d(dtype=wp.vec3),
    tracked: wp.array(dtype=int),
    w: int,
    sigma: float,
) -> float:
    """exp(−mean_b ‖p̂_rel,b − p_b‖² / σ²) over the tracked bodies (anchor-relative targets)."""
    e = wp.float32(0.0)
    for k in range(tracked.shape[0]):
        b = tracked[k]
        e += wp.length_sq(ref_pos_rel[w, b] - xpos[w, b + 1])
    return gaussian(e / float(tracked.shape[0]), sigma)


@wp.func
def reward_body_ori(
    xquat: wp.array2d(dtype=wp.quat),
    ref_quat_rel: wp.array2d(dtype=wp.quat),
    tracked: wp.array(dtype=int),
    w: int,
    sigma: float,
) -> float:
    """exp(−mean_b ‖log(R̂_b R_bᵀ)‖² / σ²) over the tracked bodies (anchor-relative targets)."""
    e = wp.float32(0.0)
    for k in range(tracked.shape[0]):
        b = tracked[k]
        e += wp.length_sq(quat_log(quat_mul(ref_quat_rel[w, b], quat_conj(xquat[w, b + 1]))))
    return gaussian(e / float(tracked.shape[0]), sigma)


@wp.func
def reward_body_vel(
    vel: wp.array2d(dtype=wp.vec3),
    ref_vel: wp.array2d(dtype=wp.vec3),
    tracked: wp.array(dtype=int),
    w: int,
    sigma: float,
) -> float:
    """exp(−mean_b ‖v̂_b − v_b‖² / σ²), global frame; used for linear and angular velocity."""
    e = wp.float32(0.0)
    for k in range(tracked.shape[0]):
        b = tracked[k]
        e += wp.length_sq(ref_vel[w, b] - vel[w, b + 1])
    return gaussian(e / float(tracked.shape[0]), sigma)


@wp.func
def reward_anchor_pos(robot_pos: wp.vec3, ref_pos: wp.vec3, sigma: float) -> float:
    """exp(−‖p̂_anchor − p_anchor‖² / σ²), global (world frame)."""
    return gaussian(wp.length_sq(ref_pos - robot_pos), sigma)


@wp.func
def reward_anchor_ori(robot_quat: wp.quat, ref_quat: wp.quat, sigma: float) -> float:
    """exp(−‖log(R̂_anchor R_anchorᵀ)‖² / σ²), global."""
    return gaussian(wp.length_sq(quat_log(quat_mul(ref_quat, quat_conj(robot_quat)))), sigma)


@wp.func
def reward_contact_mask(
    foot_contact: wp.array2d(dtype=float), ref_contact: wp.array2d(dtype=float), w: int
) -> float:
    """1 − ‖c_robot − c_ref‖₁ / 2 over the two feet (1: agree, 0: both wrong)."""
    e = wp.abs(foot_contact[w, 0] - ref_contact[w, 0]) + wp.abs(foot_contact[w, 1] - ref_contact[w, 1])
    return 1.0 - 0.5 * e


@wp.func
def reward_action_rate(
    actions: wp.array2d(dtype=float), last_actions: wp.array2d(dtype=float), w: int
) -> float:
    """‖a_t − a_{t−1}‖² (policy action space)."""
    e = wp.float32(0.0)
    for j in range(actions.shape[1]):
        d = actions[w, j] - last_actions[w, j]
        e += d * d
    return e


@wp.func
def balance_penalty(d: float, margin: float, scale: float, shape: int) -> float:
    """Penalty on the robot CoM–CoP horizontal distance d (m), e = max(d − margin, 0):
    shape 0 "gaussian": 1 − exp(−e²/scale²) (0 inside the margin, → 1 far out; default);
    shape 1 "exp": 1 − exp(−e/scale²); shape 2 "paper": exp(−e/scale²) as the table prints it."""
    e = wp.max(d - margin, 0.0)
    s2 = scale * scale
    if shape == 0:
        return 1.0 - wp.exp(-e * e / s2)
    if shape == 1:
        return 1.0 - wp.exp(-e / s2)
    return wp.exp(-e / s2)


@wp.func
def reward_joint_limits(
    qpos: wp.array2d(dtype=float), lower: wp.array(dtype=float), upper: wp.array(dtype=float), w: int
) -> float:
    """Σ_j [max(l_j − θ_j, 0) + max(θ_j − u_j, 0)] (rad) against the soft limits."""
    e = wp.float32(0.0)
    for j in range(lower.shape[0]):
        q = qpos[w, 7 + j]
        e += wp.max(lower[j] - q, 0.0) + wp.max(q - upper[j], 0.0)
    return e


# ------------------------------------------------------------------------------------------- kernel
@dataclass(frozen=True)
class RewardInputs:
    """The robot-side arrays the reward reads, (N, ...) on the computer's device; field order = the kernel's
    "Data in (robot)" parameters. The env binds its persistent buffers once (``TrackingEnv.reward_inputs``),
    so every step (and a captured CUDA graph) reads the same arrays."""

    qpos: wp.array  # (N, 36) float32
    xpos: wp.array  # (N, 31) vec3, world body first
    xquat: wp.array  # (N, 31) quat
    body_lin_vel: wp.array  # (N, 31) vec3, world frame
    body_ang_vel: wp.array  # (N, 31) vec3, world frame
    com: wp.array  # (N,) vec3, robot CoM (world)
    cop: wp.array  # (N,) vec3, robot CoP (world; ``ContactSensor``)
    foot_contact: wp.array  # (N, 2) float32 0/1
    undesired_count: wp.array  # (N,) float32 (``ContactSensor``)
    actions: wp.array  # (N, 29) float32
    last_actions: wp.array  # (N, 29) float32
    terminated: wp.array  # (N,) bool, failures (not time-outs)

    def arrays(self) -> list[wp.array]:
        """The arrays in field (kernel parameter) order."""
        return [getattr(self, f.name) for f in fields(self)]


# ``kernels.reference.ReferenceState`` fields the kernel reads, in its "Data in (reference)" order.
REF_FIELDS = (
    "joint_pos",
    "body_pos_w",
    "body_quat_w",
    "body_pos_relative_w",
    "body_quat_relative_w",
    "body_lin_vel_w",
    "body_ang_vel_w",
    "com_w",
    "cop_w",
    "contact",
)


@wp.kernel
def reward_kernel(
    # Model:
    p: RewardParams,
    tracked: wp.array(dtype=int),
    anchor: int,
    soft_lower: wp.array(dtype=float),
    soft_upper: wp.array(dtype=float),
    # Data in (robot, RewardInputs order):
    qpos_in: wp.array2d(dtype=float),
    xpos_in: wp.array2d(dtype=wp.vec3),
    xquat_in: wp.array2d(dtype=wp.quat),
    body_lin_vel_in: wp.array2d(dtype=wp.vec3),
    body_ang_vel_in: wp.array2d(dtype=wp.vec3),
    com_in: wp.array(dtype=wp.vec3),
    cop_in: wp.array(dtype=wp.vec3),
    foot_contact_in: wp.array2d(dtype=float),
    undesired_count_in: wp.array(dtype=float),
    actions_in: wp.array2d(dtype=float),
    last_actions_in: wp.array2d(dtype=float),
    terminated_in: wp.array(dtype=wp.bool),
    # Data in (reference, REF_FIELDS order):
    ref_joint_pos_in: wp.array2d(dtype=float),
    ref_body_pos_w_in: wp.array2d(dtype=wp.vec3),
    ref_body_quat_w_in: wp.array2d(dtype=wp.quat),
    ref_body_pos_rel_in: wp.array2d(dtype=wp.vec3),
    ref_body_quat_rel_in: wp.array2d(dtype=wp.quat),
    ref_body_lin_vel_in: wp.array2d(dtype=wp.vec3),
    ref_body_ang_vel_in: wp.array2d(dtype=wp.vec3),
    ref_com_in: wp.array(dtype=wp.vec3),
    ref_cop_in: wp.array(dtype=wp.vec3),
    ref_contact_in: wp.array2d(dtype=float),
    # Data out:
    reward_out: wp.array(dtype=float),
    terms_out: wp.array2d(dtype=float),
    w_track_out: wp.array(dtype=float),
):
    """Per world: every reward term (unweighted) and the weighted total, from robot and reference inputs."""
    w = wp.tid()
    wt = com_aware_tracking_weight(ref_com_in[w], ref_cop_in[w], p)
    w_track_out[w] = wt
    v = vec_terms()
    v[T_JOINT_POS] = reward_joint_pos(qpos_in, ref_joint_pos_in, w, p.sigmas[T_JOINT_POS])
    v[T_BODY_POS] = reward_body_pos(xpos_in, ref_body_pos_rel_in, tracked, w, p.sigmas[T_BODY_POS])
    v[T_BODY_ORI] = reward_body_ori(xquat_in, ref_body_quat_rel_in, tracked, w, p.sigmas[T_BODY_ORI])
    v[T_BODY_LIN_VEL] = reward_body_vel(
        body_lin_vel_in, ref_body_lin_vel_in, tracked, w, p.sigmas[T_BODY_LIN_VEL]
    )
    v[T_BODY_ANG_VEL] = reward_body_vel(
        body_ang_vel_in, ref_body_ang_vel_in, tracked, w, p.sigmas[T_BODY_ANG_VEL]
    )
    v[T_ANCHOR_POS] = reward_anchor_pos(
        xpos_in[w, anchor + 1], ref_body_pos_w_in[w, anchor], p.sigmas[T_ANCHOR_POS]
    )
    v[T_ANCHOR_ORI] = reward_anchor_ori(
        xquat_in[w, anchor + 1], ref_body_quat_w_in[w, anchor], p.sigmas[T_ANCHOR_ORI]
    )
    v[T_CONTACT_MASK] = reward_contact_mask(foot_contact_in, ref_contact_in, w)
    v[T_ACTION_RATE] = reward_action_rate(actions_in, last_actions_in, w)
    v[T_UNDESIRED_CONTACTS] = undesired_count_in[w]
    d = horizontal_distance(com_in[w], cop_in[w])
    v[T_BALANCE] = balance_penalty(d, p.balance_margin, p.balance_scale, p.balance_shape)
    if terminated_in[w]:
        v[T_TERMINATION] = 1.0
    v[T_JOINT_LIMITS] = reward_joint_limits(qpos_in, soft_lower, soft_upper, w)
    total = wp.float32(0.0)
    for k in range(NUM_TERMS):
        x = v[k]
        if p.w_track_mask[k] != 0.0:  # RewardTerm.w_track
            x = wt * x
        t = p.weights[k] * x
        terms_out[w, k] = t
        total += t
    reward_out[w] = total


class RewardComputer:
    """Holds the reward parameters and tables; ``compute(...)`` writes ``reward``/``terms``/``w_track``."""

    def __init__(
        self, cfg: RewardConfig, mjm: mujoco.MjModel, nworld: int, device: wp.context.Devicelike = None
    ):
        self.cfg = cfg
        self.device = wp.get_device(device)
        self.params = reward_params(cfg)
        lower, upper = soft_joint_limits(mjm, cfg.soft_limit_factor)
        with wp.ScopedDevice(self.device):
            self.tracked = wp.array(robot.body_indices(robot.TRACKED_BODIES), dtype=int)
            self.soft_lower = wp.array(lower, dtype=float)
            self.soft_upper = wp.array(upper, dtype=float)
            self.reward = wp.zeros(nworld, dtype=float)
            self.terms = wp.zeros((nworld, NUM_TERMS), dtype=float)
            self.w_track = wp.zeros(nworld, dtype=float)
        self.anchor = robot.body_index(robot.ANCHOR_BODY)

    def compute(self, robot: RewardInputs, ref) -> None:
        """One launch over worlds: writes ``reward``, ``terms`` and ``w_track`` from ``robot`` and ``ref``
        (a ``kernels.reference.ReferenceState``)."""
        wp.launch(
            reward_kernel,
            dim=self.reward.shape[0],
            inputs=[
                self.params,
                self.tracked,
                self.anchor,
                self.soft_lower,
                self.soft_upper,
                *robot.arrays(),
                *[getattr(ref, name) for name in REF_FIELDS],
            ],
            outputs=[self.reward, self.terms, self.w_track],
            device=self.device,
        )
