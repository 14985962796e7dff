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
from dataclasses import dataclass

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


@wp.kernel
def termination_kernel(
    root_height: float,
    anchor_gravity: float,
    ee_height: float,
    root_pos: float,
    time_out_at_clip_end: int,
    max_episode_length: int,
    root: int,
    anchor: int,
    ee: wp.array(dtype=int),
    qpos: wp.array2d(dtype=float),
    qvel: wp.array2d(dtype=float),
    xpos: wp.array2d(dtype=wp.vec3),
    xquat: wp.array2d(dtype=wp.quat),
    ref_body_pos_w: wp.array2d(dtype=wp.vec3),
    ref_body_quat_w: wp.array2d(dtype=wp.quat),
    ref_body_pos_rel: wp.array2d(dtype=wp.vec3),
    time: wp.array(dtype=float),
    clip_duration: wp.array(dtype=float),
    dt: float,
    episode_length: wp.array(dtype=int),
    # out
    terminated: wp.array(dtype=wp.bool),
    time_out: wp.array(dtype=wp.bool),
    nonfinite: wp.array(dtype=wp.bool),
    reason: wp.array(dtype=int),
):
    """Per world: termination flags (tracking thresholds, non-finite state), time-outs, first reason."""
    w = wp.tid()
    bits = 0
    if not state_is_finite(qpos, qvel, w):
        bits = 16
    else:
        p_root = xpos[w, root + 1]
        p_ref = ref_body_pos_w[w, root]
        if exceeds(wp.abs(p_root[2] - p_ref[2]), root_height):
            bits = bits | 1
        if exceeds(anchor_gravity_error(xquat[w, anchor + 1], ref_body_quat_w[w, anchor]), anchor_gravity):
            bits = bits | 2
        if exceeds(ee_height_error(xpos, ref_body_pos_rel, ee, w), ee_height):
            bits = bits | 4
        if exceeds(wp.length(p_root - p_ref), root_pos):
            bits = bits | 8
    failed = bits != 0
    out_of_time = False
    if time_out_at_clip_end != 0 and time[w] >= clip_duration[w] - 0.5 * dt:
        out_of_time = True
    if max_episode_length > 0 and episode_length[w] >= max_episode_length:
        out_of_time = True
    terminated[w] = failed
    time_out[w] = out_of_time and not failed
    nonfinite[w] = bits == 16
    reason[w] = bits


class TerminationChecker:
    """Preallocated ``terminated``, ``time_out``, ``nonfinite`` (alias ``nan``) (N,) bool and ``reason``
    (N,) int32 bitmask (``REASON_BITS``)."""

    def __init__(self, cfg: TerminationConfig, nworld: int, device: wp.context.Devicelike = None):
        self.cfg = cfg
        self.device = wp.get_device(device)
        self.root = robot.body_index(robot.ROOT_BODY)
        self.anchor = robot.body_index(robot.ANCHOR_BODY)
        with wp.ScopedDevice(self.device):
            self.ee = wp.array(robot.body_indices(robot.END_EFFECTOR_BODIES), dtype=int)
            self.terminated = wp.zeros(nworld, dtype=wp.bool)
            self.time_out = wp.zeros(nworld, dtype=wp.bool)
            self.nonfinite = wp.zeros(nworld, dtype=wp.bool)
            self.reason = wp.zeros(nworld, dtype=int)
        self.nan = self.nonfinite

    def compute(
        self,
        qpos: wp.array,
        qvel: wp.array,
        xpos: wp.array,
        xquat: wp.array,
        ref,
        episode_length: wp.array,
        max_episode_length: int,
        time: wp.array,
        clip_duration: wp.array,
        dt: float,
    ) -> None:
        """One launch over worlds.

        Args:
            qpos: (N, nq) float32 joint positions.
            qvel: (N, nv) float32 joint velocities.
            xpos: (N, 31) vec3 body positions (world body first).
            xquat: (N, 31) quat wxyz body orientations.
            ref: ``kernels.reference.ReferenceState`` (body_pos_w, body_quat_w, body_pos_relative_w).
            episode_length: (N,) int32 policy steps.
            max_episode_length: policy steps; ≤ 0 disables that time-out.
            time: (N,) float32 s into the clip.
            clip_duration: (N,) float32 s, (L − 1)/fps of each world's clip.
            dt: policy step (s).
        """
        c = self.cfg
        wp.launch(
            termination_kernel,
            dim=self.terminated.shape[0],
            inputs=[
                _thr(c.root_height),
                _thr(c.anchor_gravity),
                _thr(c.ee_height),
                _thr(c.root_pos),
                int(c.time_out_at_clip_end),
                int(max_episode_length),
                self.root,
                self.anchor,
                self.ee,
                qpos,
                qvel,
                xpos,
                xquat,
                ref.body_pos_w,
                ref.body_quat_w,
                ref.body_pos_relative_w,
                time,
                clip_duration,
                float(dt),
                episode_length,
            ],  # fmt: skip
            outputs=[self.terminated, self.time_out, self.nonfinite, self.reason],
            device=self.device,
        )
