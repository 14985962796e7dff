"""Per-step reference lookup from the motion library, and BeyondMimic-style anchor-relative targets.

Lookup: world w plays clip ``clip_id[w]`` at ``time[w]`` seconds, clamped to the clip,
``[0, (L − 1)/fps]``. Frame position ``s = t·fps`` sits between frames ``i0 = ⌊s⌋`` and
``i1 = min(i0 + 1, L − 1)``: every field is linearly interpolated with ``α = s − i0``, quaternions
by slerp (shortest arc); contact flags too (as the library's ``frame_numpy``), so they are 0/1
on frames and fractional only between frames (policy steps land on frames at 50 Hz).
Positions (bodies, CoM, CoP) get the world's ``origin`` offset added (env spacing; may be zero).

Relative targets (anchor = ``robot.ANCHOR_BODY``, torso_link): with the robot's anchor pose
``(p_a, q_a)`` from the sim and the reference anchor pose ``(p̂_a, q̂_a)``,

    δq = yaw(q_a ⊗ q̂_a⁻¹)                     (heading-only, world z)
    δp = (p_a.x, p_a.y, p̂_a.z)
    body_pos_relative_w[b]  = δp + R(δq)(p̂_b − p̂_a)
    body_quat_relative_w[b] = δq ⊗ q̂_b

i.e. the reference pose re-rooted under the robot's anchor, keeping the reference height and the
reference's roll/pitch. Anchor transforms for observations: ``anchor_pos_b = R(q_a)ᵀ(p̂_a − p_a)``
and ``anchor_quat_b = q_a⁻¹ ⊗ q̂_a`` (the reference anchor in the robot anchor frame).

All quaternions are wxyz; world frame, metres, seconds, rad/s. Robot arrays (``xpos``, ``xquat``)
are mujoco-warp's (nworld, 31) with the world body first; reference body arrays have 30 columns.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Protocol

import warp as wp

from fast_warp import robot
from fast_warp.kernels.quat import quat_conj, quat_mul, quat_rotate, quat_rotate_inv, quat_slerp, yaw_quat

NJ = robot.NUM_JOINTS
NB = robot.NUM_BODIES
ANCHOR = robot.body_index(robot.ANCHOR_BODY)


class MotionArrays(Protocol):
    """What the lookup reads from ``fast_warp.motions.library.MotionLibrary`` (flat over F frames)."""

    joint_pos: wp.array  # (F, 29) float32
    joint_vel: wp.array  # (F, 29) float32
    body_pos_w: wp.array  # (F, 30) vec3
    body_quat_w: wp.array  # (F, 30) quat (wxyz)
    body_lin_vel_w: wp.array  # (F, 30) vec3
    body_ang_vel_w: wp.array  # (F, 30) vec3
    com_w: wp.array  # (F,) vec3
    cop_w: wp.array  # (F,) vec3
    contact: wp.array  # (F, 2) float32
    clip_start: wp.array  # (M,) int32
    clip_length: wp.array  # (M,) int32
    fps: float


@dataclass
class ReferenceState:
    """Per-world reference at the current step (outputs of ``lookup_reference``), N worlds."""

    joint_pos: wp.array  # (N, 29) float32, rad
    joint_vel: wp.array  # (N, 29) float32, rad/s
    body_pos_w: wp.array  # (N, 30) vec3, m (with origin)
    body_quat_w: wp.array  # (N, 30) quat wxyz
    body_lin_vel_w: wp.array  # (N, 30) vec3, m/s, body-origin velocity
    body_ang_vel_w: wp.array  # (N, 30) vec3, rad/s
    com_w: wp.array  # (N,) vec3, m (with origin)
    cop_w: wp.array  # (N,) vec3, m (with origin)
    contact: wp.array  # (N, 2) float32 in [0, 1], left/right foot
    body_pos_relative_w: wp.array  # (N, 30) vec3, m: targets re-rooted under the robot anchor
    body_quat_relative_w: wp.array  # (N, 30) quat wxyz
    yaw_delta: wp.array  # (N,) quat wxyz: δq
    anchor_pos_b: wp.array  # (N,) vec3, m: reference anchor position in the robot anchor frame
    anchor_quat_b: wp.array  # (N,) quat wxyz: q_a⁻¹ ⊗ q̂_a

    @classmethod
    def zeros(cls, nworld: int, device: wp.context.Devicelike = None) -> ReferenceState:
        """Allocate zeroed (identity quaternions) per-world reference buffers for ``nworld`` worlds on
        ``device``.
        """
        v3, q = wp.vec3, wp.quat
        shapes = {
            "joint_pos": ((nworld, NJ), float), "joint_vel": ((nworld, NJ), float),
            "body_pos_w": ((nworld, NB), v3), "body_quat_w": ((nworld, NB), q),
            "body_lin_vel_w": ((nworld, NB), v3), "body_ang_vel_w": ((nworld, NB), v3),
            "com_w": (nworld, v3), "cop_w": (nworld, v3), "contact": ((nworld, 2), float),
            "body_pos_relative_w": ((nworld, NB), v3), "body_quat_relative_w": ((nworld, NB), q),
            "yaw_delta": (nworld, q), "anchor_pos_b": (nworld, v3), "anchor_quat_b": (nworld, q),
        }  # fmt: skip
        out = cls(**{k: wp.zeros(s, dtype=t, device=device) for k, (s, t) in shapes.items()})
        for a in (out.body_quat_w, out.body_quat_relative_w, out.yaw_delta, out.anchor_quat_b):
            a.fill_(wp.quat(1.0, 0.0, 0.0, 0.0))
        return out

    def torch(self) -> dict:
        """Zero-copy torch views of every field, by name."""
        return {f.name: wp.to_torch(getattr(self, f.name)) for f in fields(self)}


@wp.func
def frame_blend(clip_start: int, clip_length: int, fps: float, t: float):
    """(global frame i0, global frame i1, α) of time t (s) clamped to [0, (L−1)/fps]."""
    last = clip_length - 1
    s = wp.clamp(t * fps, 0.0, float(last))
    i0 = wp.min(int(wp.floor(s)), last)
    i1 = wp.min(i0 + 1, last)
    a = wp.clamp(s - float(i0), 0.0, 1.0)
    return clip_start + i0, clip_start + i1, a


@wp.func
def lerp3(a: wp.vec3, b: wp.vec3, t: float) -> wp.vec3:
    """Linear interpolation a + t·(b − a) of two vec3."""
    return a + t * (b - a)


@wp.func
def anchor_yaw_delta(robot_anchor_quat: wp.quat, ref_anchor_quat: wp.quat) -> wp.quat:
    """δq = yaw(q_a ⊗ q̂_a⁻¹): heading rotation taking the reference anchor onto the robot's."""
    return yaw_quat(quat_mul(robot_anchor_quat, quat_conj(ref_anchor_quat)))


@wp.kernel
def reference_bodies_kernel(
    clip_start: wp.array(dtype=int),
    clip_length: wp.array(dtype=int),
    fps: float,
    m_body_pos: wp.array2d(dtype=wp.vec3),
    m_body_quat: wp.array2d(dtype=wp.quat),
    m_body_lin_vel: wp.array2d(dtype=wp.vec3),
    m_body_ang_vel: wp.array2d(dtype=wp.vec3),
    clip_id: wp.array(dtype=int),
    time: wp.array(dtype=float),
    origin: wp.array(dtype=wp.vec3),
    xpos: wp.array2d(dtype=wp.vec3),
    xquat: wp.array2d(dtype=wp.quat),
    anchor: int,
    mask: wp.array(dtype=wp.bool),
    masked: int,
    # out
    body_pos_w: wp.array2d(dtype=wp.vec3),
    body_quat_w: wp.array2d(dtype=wp.quat),
    body_lin_vel_w: wp.array2d(dtype=wp.vec3),
    body_ang_vel_w: wp.array2d(dtype=wp.vec3),
    body_pos_relative_w: wp.array2d(dtype=wp.vec3),
    body_quat_relative_w: wp.array2d(dtype=wp.quat),
):
    """Per (world, tracked body): interpolated reference body pose/velocity, absolute and re-rooted under the
    robot anchor.
    """
    w, b = wp.tid()
    if masked != 0 and not mask[w]:
        return
    c = clip_id[w]
    i0, i1, a = frame_blend(clip_start[c], clip_length[c], fps, time[w])
    o = origin[w]
    pos = lerp3(m_body_pos[i0, b], m_body_pos[i1, b], a) + o
    quat = quat_slerp(m_body_quat[i0, b], m_body_quat[i1, b], a)
    body_pos_w[w, b] = pos
    body_quat_w[w, b] = quat
    body_lin_vel_w[w, b] = lerp3(m_body_lin_vel[i0, b], m_body_lin_vel[i1, b], a)
    body_ang_vel_w[w, b] = lerp3(m_body_ang_vel[i0, b], m_body_ang_vel[i1, b], a)

    ref_anchor_pos = lerp3(m_body_pos[i0, anchor], m_body_pos[i1, anchor], a) + o
    ref_anchor_quat = quat_slerp(m_body_quat[i0, anchor], m_body_quat[i1, anchor], a)
    robot_anchor_pos = xpos[w, anchor + 1]
    dq = anchor_yaw_delta(xquat[w, anchor + 1], ref_anchor_quat)
    dp = wp.vec3(robot_anchor_pos[0], robot_anchor_pos[1], ref_anchor_pos[2])
    body_pos_relative_w[w, b] = dp + quat_rotate(dq, pos - ref_anchor_pos)
    body_quat_relative_w[w, b] = quat_mul(dq, quat)


@wp.kernel
def reference_world_kernel(
    clip_start: wp.array(dtype=int),
    clip_length: wp.array(dtype=int),
    fps: float,
    m_joint_pos: wp.array2d(dtype=float),
    m_joint_vel: wp.array2d(dtype=float),
    m_body_pos: wp.array2d(dtype=wp.vec3),
    m_body_quat: wp.array2d(dtype=wp.quat),
    m_com: wp.array(dtype=wp.vec3),
    m_cop: wp.array(dtype=wp.vec3),
    m_contact: wp.array2d(dtype=float),
    clip_id: wp.array(dtype=int),
    time: wp.array(dtype=float),
    origin: wp.array(dtype=wp.vec3),
    xpos: wp.array2d(dtype=wp.vec3),
    xquat: wp.array2d(dtype=wp.quat),
    anchor: int,
    mask: wp.array(dtype=wp.bool),
    masked: int,
    # out
    joint_pos: wp.array2d(dtype=float),
    joint_vel: wp.array2d(dtype=float),
    com_w: wp.array(dtype=wp.vec3),
    cop_w: wp.array(dtype=wp.vec3),
    contact: wp.array2d(dtype=float),
    yaw_delta: wp.array(dtype=wp.quat),
    anchor_pos_b: wp.array(dtype=wp.vec3),
    anchor_quat_b: wp.array(dtype=wp.quat),
):
    """Per world: interpolated reference joints, CoM, CoP, foot contact, and the anchor yaw delta and relative
    transform.
    """
    w = wp.tid()
    if masked != 0 and not mask[w]:
        return
    c = clip_id[w]
    i0, i1, a = frame_blend(clip_start[c], clip_length[c], fps, time[w])
    for j in range(m_joint_pos.shape[1]):
        joint_pos[w, j] = m_joint_pos[i0, j] + a * (m_joint_pos[i1, j] - m_joint_pos[i0, j])
        joint_vel[w, j] = m_joint_vel[i0, j] + a * (m_joint_vel[i1, j] - m_joint_vel[i0, j])
    o = origin[w]
    com_w[w] = lerp3(m_com[i0], m_com[i1], a) + o
    cop_w[w] = lerp3(m_cop[i0], m_cop[i1], a) + o
    for f in range(2):
        contact[w, f] = m_contact[i0, f] + a * (m_contact[i1, f] - m_contact[i0, f])

    ref_anchor_pos = lerp3(m_body_pos[i0, anchor], m_body_pos[i1, anchor], a) + o
    ref_anchor_quat = quat_slerp(m_body_quat[i0, anchor], m_body_quat[i1, anchor], a)
    qa = xquat[w, anchor + 1]
    yaw_delta[w] = anchor_yaw_delta(qa, ref_anchor_quat)
    anchor_pos_b[w] = quat_rotate_inv(qa, ref_anchor_pos - xpos[w, anchor + 1])
    anchor_quat_b[w] = quat_mul(quat_conj(qa), ref_anchor_quat)


def lookup_reference(
    motion: MotionArrays,
    clip_id: wp.array,
    time: wp.array,
    origin: wp.array,
    xpos: wp.array,
    xquat: wp.array,
    out: ReferenceState,
    mask: wp.array | None = None,
) -> None:
    """Fill ``out`` with the reference of every world at its (clip, time) (two launches, no sync).

    Args:
        motion: motion library arrays (``MotionArrays``).
        clip_id: (N,) int32 clip index per world.
        time: (N,) float32 seconds into the clip.
        origin: (N,) vec3 world-frame offset added to reference positions.
        xpos: (N, 31) vec3, the robot's body positions (mujoco-warp ``data``), for the relative
            targets and anchor transforms.
        xquat: (N, 31) quat wxyz, the robot's body orientations.
        out: preallocated ``ReferenceState.zeros(N)``.
        mask: (N,) bool, or None (every world): only these worlds' rows are written, the others are
            left as they are (the reset path needs the reference of the reset worlds only).
    """
    m, o = motion, out
    head = [m.clip_start, m.clip_length, float(m.fps)]
    tail = [clip_id, time, origin, xpos, xquat, ANCHOR, mask, int(mask is not None)]
    dev = clip_id.device
    n = clip_id.shape[0]
    wp.launch(
        reference_bodies_kernel,
        dim=(n, NB),
        inputs=head + [m.body_pos_w, m.body_quat_w, m.body_lin_vel_w, m.body_ang_vel_w] + tail,
        outputs=[
            o.body_pos_w,
            o.body_quat_w,
            o.body_lin_vel_w,
            o.body_ang_vel_w,
            o.body_pos_relative_w,
            o.body_quat_relative_w,
        ],  # fmt: skip
        device=dev,
    )
    wp.launch(
        reference_world_kernel,
        dim=n,
        inputs=head
        + [m.joint_pos, m.joint_vel, m.body_pos_w, m.body_quat_w, m.com_w, m.cop_w, m.contact]
        + tail,
        outputs=[
            o.joint_pos,
            o.joint_vel,
            o.com_w,
            o.cop_w,
            o.contact,
            o.yaw_delta,
            o.anchor_pos_b,
            o.anchor_quat_b,
        ],  # fmt: skip
        device=dev,
    )
