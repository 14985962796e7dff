"""Episode termination (failures) and time-outs, per world, under named evaluation protocols.

Failures (``terminated``), each switched off by a ``None`` threshold in ``TerminationConfig``:

- root height: |z_root − ẑ_root| > root_height (pelvis, world z, m);
- anchor orientation: |g_z(q̂_anchor) − g_z(q_anchor)| > anchor_gravity, g = (0, 0, −1) expressed in
  the anchor frame (projected gravity; its z component, unitless, 0.8 in the paper);
- end-effector height: any of ``robot.END_EFFECTOR_BODIES`` (ankles, wrists) with
  |z_b − ẑ_rel,b| > ee_height against the anchor-relative targets (m);
- root position: ‖p_root − p̂_root‖ > root_pos (3-D, world frame, m);
- non-finite state: any NaN/Inf in qpos or qvel (also flagged in ``nonfinite``).

Time-outs (``time_out``, kept apart for bootstrapping): the reference reached the last frame of its
clip (``time ≥ duration − dt/2``, duration = (L − 1)/fps, the half step absorbing float32 drift of
the accumulated time) or ``episode_length ≥ max_episode_length`` (> 0). A world that fails on
its last step counts as terminated, not timed out. ``reason`` is a bitmask of the failed checks
(``REASON_BITS``) for logging.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, fields

import warp as wp

from fast_warp import robot
from fast_warp.kernels.quat import projected_gravity

REASON_BITS: dict[str, int] = {
    "root_height": 1,
    "anchor_gravity": 2,
    "ee_height": 4,
    "root_pos": 8,
    "nonfinite": 16,
}
PROTOCOLS: tuple[str, ...] = ("train", "base_comparison", "com_ablation")
_OFF = -1.0  # kernel encoding of a disabled threshold


@dataclass
class TerminationConfig:
    """Thresholds (m, or unitless for anchor_gravity); None disables a check."""

    root_height: float | None = 0.25
    anchor_gravity: float | None = 0.8
    ee_height: float | None = 0.25
    root_pos: float | None = None
    time_out_at_clip_end: bool = True

    @classmethod
    def from_protocol(cls, name: str, base: TerminationConfig | None = None) -> TerminationConfig:
        """Protocol ``name`` applied on top of ``base`` (default: training thresholds).

        "train": paper appendix (also the fast-adaptation experiments); "base_comparison": + root
        position > 2 m, no orientation check; "com_ablation": root position > 1.5 m, end-effector
        heights relaxed to 0.5 m, no orientation check.
        """
        base = base or cls()
        if name == "train":
            return dataclasses.replace(base)
        if name == "base_comparison":
            return dataclasses.replace(base, anchor_gravity=None, root_pos=2.0)
        if name == "com_ablation":
            return dataclasses.replace(base, anchor_gravity=None, root_pos=1.5, ee_height=0.5)
        raise ValueError(f"unknown termination protocol {name!r}; choose from {PROTOCOLS}")


def _thr(x: float | None) -> float:
    return _OFF if x is None else float(x)


@wp.func
def exceeds(err: float, threshold: float) -> bool:
    """True when err > threshold for an enabled (≥ 0) threshold."""
    return threshold >= 0.0 and err > threshold


@wp.func
def state_is_finite(qpos: wp.array2d(dtype=float), qvel: wp.array2d(dtype=float), w: int) -> bool:
    """True when every entry of world ``w``'s ``qpos`` and ``qvel`` rows is finite."""
    for i in range(qpos.shape[1]):
        if not wp.isfinite(qpos[w, i]):
            return False
    for i in range(qvel.shape[1]):
        if not wp.isfinite(qvel[w, i]):
            return False
    return True


@wp.func
def anchor_gravity_error(robot_quat: wp.quat, ref_quat: wp.quat) -> float:
    """|g_z(reference) − g_z(robot)| of the projected gravity in the anchor frame."""
    return wp.abs(projected_gravity(ref_quat)[2] - projected_gravity(robot_quat)[2])


@wp.func
def ee_height_error(
    xpos: wp.array2d(dtype=wp.vec3), ref_pos_rel: wp.array2d(dtype=wp.vec3), ee: wp.array(dtype=int), w: int
) -> float:
    """Largest |z_b − ẑ_rel,b| over the end-effector bodies (m)."""
    e = wp.float32(0.0)
    for k in range(ee.shape[0]):
        b = ee[k]
        e = wp.max(e, wp.abs(xpos[w, b + 1][2] - ref_pos_rel[w, b][2]))
    return e


# ------------------------------------------------------------------------------------------- kernel
@dataclass(frozen=True)
class TerminationInputs:
    """The robot-side arrays the checks read, (N, ...) on the checker's device; field order = the kernel's
    "Data in (robot)" parameters. The env binds its persistent buffers once
    (``TrackingEnv.termination_inputs``), so every step (and a captured CUDA graph) reads the same arrays."""

    qpos: wp.array  # (N, nq) float32
    qvel: wp.array  # (N, nv) float32
    xpos: wp.array  # (N, 31) vec3, world body first
    xquat: wp.array  # (N, 31) quat wxyz, world body first
    time: wp.array  # (N,) float32, s into the clip
    clip_duration: wp.array  # (N,) float32, s: (L − 1)/fps of each world's clip
    episode_length: wp.array  # (N,) int32, policy steps

    def arrays(self) -> list[wp.array]:
        """The arrays in field (kernel parameter) order."""
        return [getattr(self, f.name) for f in fields(self)]


# ``kernels.reference.ReferenceState`` fields the kernel reads, in its "Data in (reference)" order.
REF_FIELDS = ("body_pos_w", "body_quat_w", "body_pos_relative_w")


@wp.kernel
def termination_kernel(
    # Model:
    root_height: float,
    anchor_gravity: float,
    ee_height: float,
    root_pos: float,
    time_out_at_clip_end: int,
    max_episode_length: int,
    dt: float,
    root: int,
    anchor: int,
    ee: wp.array(dtype=int),
    # Data in (robot, TerminationInputs order):
    qpos_in: wp.array2d(dtype=float),
    qvel_in: wp.array2d(dtype=float),
    xpos_in: wp.array2d(dtype=wp.vec3),
    xquat_in: wp.array2d(dtype=wp.quat),
    time_in: wp.array(dtype=float),
    clip_duration_in: wp.array(dtype=float),
    episode_length_in: wp.array(dtype=int),
    # Data in (reference, REF_FIELDS order):
    ref_body_pos_w_in: wp.array2d(dtype=wp.vec3),
    ref_body_quat_w_in: wp.array2d(dtype=wp.quat),
    ref_body_pos_rel_in: wp.array2d(dtype=wp.vec3),
    # Data out:
    terminated_out: wp.array(dtype=wp.bool),
    time_out_out: wp.array(dtype=wp.bool),
    nonfinite_out: wp.array(dtype=wp.bool),
    reason_out: wp.array(dtype=int),
):
    """Per world: termination flags (tracking thresholds, non-finite state), time-outs, first reason."""
    w = wp.tid()
    bits = 0
    if not state_is_finite(qpos_in, qvel_in, w):
        bits = 16
    else:
        p_root = xpos_in[w, root + 1]
        p_ref = ref_body_pos_w_in[w, root]
        if exceeds(wp.abs(p_root[2] - p_ref[2]), root_height):
            bits = bits | 1
        if exceeds(
            anchor_gravity_error(xquat_in[w, anchor + 1], ref_body_quat_w_in[w, anchor]), anchor_gravity
        ):
            bits = bits | 2
        if exceeds(ee_height_error(xpos_in, ref_body_pos_rel_in, ee, w), ee_height):
            bits = bits | 4
        if exceeds(wp.length(p_root - p_ref), root_pos):
            bits = bits | 8
    failed = bits != 0
    out_of_time = False
    if time_out_at_clip_end != 0 and time_in[w] >= clip_duration_in[w] - 0.5 * dt:
        out_of_time = True
    if max_episode_length > 0 and episode_length_in[w] >= max_episode_length:
        out_of_time = True
    terminated_out[w] = failed
    time_out_out[w] = out_of_time and not failed
    nonfinite_out[w] = bits == 16
    reason_out[w] = bits


class TerminationChecker:
    """Preallocated ``terminated``, ``time_out``, ``nonfinite`` (alias ``nan``) (N,) bool and ``reason``
    (N,) int32 bitmask (``REASON_BITS``).

    The model side is fixed at construction: the thresholds of ``cfg``, the policy step ``dt`` (s; the
    clip-end time-out fires half a step early) and ``max_episode_length`` (policy steps; ≤ 0 disables
    that time-out)."""

    def __init__(
        self,
        cfg: TerminationConfig,
        nworld: int,
        device: wp.context.Devicelike = None,
        *,
        dt: float,
        max_episode_length: int = 0,
    ):
        self.cfg = cfg
        self.device = wp.get_device(device)
        self.dt, self.max_episode_length = float(dt), int(max_episode_length)
        self.root = robot.body_index(robot.ROOT_BODY)
        self.anchor = robot.body_index(robot.ANCHOR_BODY)
        with wp.ScopedDevice(self.device):
            self.ee = wp.array(robot.body_indices(robot.END_EFFECTOR_BODIES), dtype=int)
            self.terminated = wp.zeros(nworld, dtype=wp.bool)
            self.time_out = wp.zeros(nworld, dtype=wp.bool)
            self.nonfinite = wp.zeros(nworld, dtype=wp.bool)
            self.reason = wp.zeros(nworld, dtype=int)
        self.nan = self.nonfinite
        c = cfg
        self._model = [
            _thr(c.root_height),
            _thr(c.anchor_gravity),
            _thr(c.ee_height),
            _thr(c.root_pos),
            int(c.time_out_at_clip_end),
            self.max_episode_length,
            self.dt,
            self.root,
            self.anchor,
            self.ee,
        ]  # the kernel's "Model" parameters, in order

    def compute(self, robot: TerminationInputs, ref) -> None:
        """One launch over worlds: writes ``terminated``, ``time_out``, ``nonfinite`` and ``reason`` from
        ``robot`` and ``ref`` (a ``kernels.reference.ReferenceState``; ``REF_FIELDS`` are read)."""
        wp.launch(
            termination_kernel,
            dim=self.terminated.shape[0],
            inputs=[*self._model, *robot.arrays(), *[getattr(ref, name) for name in REF_FIELDS]],
            outputs=[self.terminated, self.time_out, self.nonfinite, self.reason],
            device=self.device,
        )
