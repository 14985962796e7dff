"""Eager-PyTorch twin of one ``TrackingEnv.step``'s task kernels: the benchmark baseline.

Same quantities and formulas as ``kernels/`` (body-origin velocities, whole-body CoM, foot contact
forces/CoP/slip/undesired contacts, reference lookup with anchor-relative targets, terminations,
every reward term with the CoM-aware weight, actor/critic observations, pushes and the reset path:
sampler, randomisation, reference-state initialisation), written as a competent PyTorch user would:
batched over worlds, float32, on the env's device, torch views of mujoco-warp's arrays
(``wp.to_torch``), ``index_add_`` for per-world accumulation over contact slots, ``torch.where``
instead of host-side masks, no Python loops over worlds or bodies and no host syncs.

Random draws (noise, sampler, randomisation) use torch's generator, so they match the kernels in
distribution only; everything else matches to float32 rounding (tests/test_torch_twin.py).
Quaternions are wxyz, tensors (..., 4); world frame; robot arrays have 31 columns (world first).
"""

from __future__ import annotations

import math

import numpy as np
import torch
import warp as wp

from fast_warp import robot
from fast_warp.kernels.contacts import contact_tables
from fast_warp.kernels.observations import ObsNoiseConfig
from fast_warp.kernels.randomization import FRICTION_MODES
from fast_warp.kernels.rewards import BALANCE_SHAPES, REWARD_TABLE, RewardConfig, soft_joint_limits
from fast_warp.kernels.terminations import TerminationConfig
from fast_warp.sim.scene import FOOT_GEOM_RE, geom_ids

T = torch.Tensor
ANCHOR = robot.body_index(robot.ANCHOR_BODY)
ROOT = robot.body_index(robot.ROOT_BODY)


# ------------------------------------------------------------------------------ quaternions (wxyz)
def cross(a: T, b: T) -> T:
    return torch.linalg.cross(a, b, dim=-1)


def qmul(a: T, b: T) -> T:
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        (
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ),
        -1,
    )


def qconj(q: T) -> T:
    return torch.cat((q[..., :1], -q[..., 1:]), -1)


def qnormalize(q: T) -> T:
    n = q.norm(dim=-1, keepdim=True)
    ident = torch.zeros_like(q)
    ident[..., 0] = 1.0
    return torch.where(n < 1e-9, ident, q / n.clamp_min(1e-9))


def qrot(q: T, v: T) -> T:
    """R(q) v."""
    u = q[..., 1:]
    t = 2.0 * cross(u, v)
    return v + q[..., :1] * t + cross(u, t)


def qrot_inv(q: T, v: T) -> T:
    """R(q)ᵀ v."""
    u = -q[..., 1:]
    t = 2.0 * cross(u, v)
    return v + q[..., :1] * t + cross(u, t)


def qlog(q: T) -> T:
    """Rotation vector along the shortest path (angle in [0, π])."""
    flip = q[..., :1] < 0.0
    w = torch.where(flip, -q[..., :1], q[..., :1])
    v = torch.where(flip, -q[..., 1:], q[..., 1:])
    s = v.norm(dim=-1, keepdim=True)
    small = 2.0 * v / w.clamp_min(1e-9)
    return torch.where(s < 1e-7, small, v * (2.0 * torch.atan2(s, w) / s.clamp_min(1e-7)))


def yaw_quat(q: T) -> T:
    """Heading-only rotation (about world z) of q."""
    w, x, y, z = q.unbind(-1)
    h = 0.5 * torch.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    zero = torch.zeros_like(h)
    return torch.stack((torch.cos(h), zero, zero, torch.sin(h)), -1)


def qslerp(a: T, b: T, t: T) -> T:
    """Shortest-arc slerp; t broadcast against a[..., 0]; lerp when nearly parallel."""
    d = (a * b).sum(-1, keepdim=True)
    b = torch.where(d < 0.0, -b, b)
    d = d.abs()
    t = t.unsqueeze(-1)
    theta = torch.acos(d.clamp(max=1.0))
    st = torch.sin(theta).clamp_min(1e-12)
    slerp = d < 0.9995
    wa = torch.where(slerp, torch.sin((1.0 - t) * theta) / st, 1.0 - t)
    wb = torch.where(slerp, torch.sin(t * theta) / st, t)
    return qnormalize(wa * a + wb * b)


def qmat(q: T) -> T:
    w, x, y, z = q.unbind(-1)
    m = (
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    )  # fmt: skip
    return torch.stack(m, -1).unflatten(-1, (3, 3))


def rot6d(q: T) -> T:
    """First two columns of R(q), row by row: (..., 6)."""
    return qmat(q)[..., :2].flatten(-2)


def quat_from_rpy(rpy: T) -> T:
    """Extrinsic X-Y-Z Euler angles → wxyz, R = Rz Ry Rx."""
    cr, cp, cy = torch.cos(0.5 * rpy).unbind(-1)
    sr, sp, sy = torch.sin(0.5 * rpy).unbind(-1)
    return torch.stack(
        (
            cy * cr * cp + sy * sr * sp,
            cy * sr * cp - sy * cr * sp,
            cy * cr * sp + sy * sr * cp,
            sy * cr * cp - cy * sr * sp,
        ),
        -1,
    )


def in_heading(q: T, p: T, origin: T) -> T:
    """(p − origin) in the yaw-only frame of q."""
    return qrot_inv(yaw_quat(q), p - origin)


def horizontal_distance(a: T, b: T) -> T:
    return (a[..., :2] - b[..., :2]).norm(dim=-1)


def uniform(lo: float | T, hi: float | T, shape: tuple[int, ...], device) -> T:
    """U[lo, hi); lo/hi floats or (3,) device tensors (per component)."""
    return lo + (hi - lo) * torch.rand(shape, device=device)


# ------------------------------------------------------------------------------ the twin
class TorchTwin:
    """PyTorch version of the task side of ``env`` (a ``TrackingEnv``), reading the same sim arrays.

    Pure functions (``body_velocities`` … ``critic_obs``) take explicit tensors and return new ones;
    ``step_task``/``reset`` run the per-step sequence on the twin's own copy of the env's task state
    (clip, time, actions, timers, sampler statistics), reading and writing the shared sim state.
    """

    def __init__(self, env):
        if env.cfg.actor_obs != "full":  # the twin ports ACTOR_LAYOUT only
            raise ValueError(f"TorchTwin: actor_obs {env.cfg.actor_obs!r} is not supported (only 'full')")
        if not env.cfg.com_aware:  # ... and CRITIC_LAYOUT, with the CoM terms
            raise ValueError("TorchTwin: com_aware=False (no CoM observations) is not supported")
        self.env, sim = env, env.sim
        self.device = dev = env.device
        self.dt = float(env.dt)
        t = wp.to_torch
        d, c = sim.data, sim.data.contact
        self.qpos, self.qvel, self.xpos, self.xquat = sim.qpos, sim.qvel, sim.xpos, sim.xquat
        self.xipos, self.cvel, self.subtree_com = sim.xipos, sim.cvel, sim.subtree_com
        self.body_mass, self.geom_xpos = sim.body_mass, t(d.geom_xpos)
        self.geom_friction, self.geom_solref = sim.geom_friction, sim.geom_solref
        self.nacon, self.c_pos, self.c_geom = t(d.nacon), t(c.pos), t(c.geom)
        self.c_worldid, self.c_efc_address, self.c_dim = t(c.worldid), t(c.efc_address), t(c.dim)
        self.efc_force = t(d.efc.force)
        self.motion = env.motions.torch
        self.fps = float(env.motions.fps)

        long = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.long, device=dev)  # noqa: E731
        f32 = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32, device=dev)  # noqa: E731
        geom_foot, geom_body, self.floor = contact_tables(sim.mjm)
        self.geom_foot, self.geom_body = long(geom_foot), long(geom_body)
        self.max_rows = max(1, 2 * (int(sim.mjm.geom_condim.max()) - 1))
        self.foot_cols = long(robot.body_indices(robot.FEET_BODIES)) + 1
        ee = robot.END_EFFECTOR_BODIES
        self.undesired = long([b for b in range(robot.NUM_BODIES) if robot.BODY_NAMES[b] not in ee])
        self.tracked = long(robot.body_indices(robot.TRACKED_BODIES))
        self.ee = long(robot.body_indices(robot.END_EFFECTOR_BODIES))
        self.keypoints = long(robot.body_indices(robot.ACTOR_KEYPOINT_BODIES))
        self.root_col = torch.arange(sim.mjm.nbody, device=dev).clamp_max(1)  # tree root of each body
        self.gravity = f32([0.0, 0.0, -1.0])
        self.contact_cfg = env.contacts
        self.term_cfg: TerminationConfig = env.terminations.cfg
        self.set_reward_config(env.rewards.cfg)
        self.noise_scale = f32((env.cfg.noise or ObsNoiseConfig()).scale_vector())
        # randomisation tables
        self.rand_cfg = rc = env.randomizer.cfg
        self.foot_geoms = long(geom_ids(sim.mjm, FOOT_GEOM_RE))
        self.nominal_joint_pos = f32(robot.DEFAULT_JOINT_POS)
        jr = np.asarray(sim.mjm.jnt_range[1:])
        self.joint_lo, self.joint_hi = f32(jr[:, 0]), f32(jr[:, 1])
        self.friction_mode = FRICTION_MODES[rc.friction_mode]
        box = lambda r: (f32([a for a, _ in r]), f32([b for _, b in r]))  # noqa: E731
        self.box = {
            k: box(getattr(rc, k)) for k in ("push_lin_vel", "push_ang_vel", "reset_pos", "reset_rpy")
        }
        self.box.update({k: box(getattr(rc, k)) for k in ("reset_lin_vel", "reset_ang_vel")})
        # sampler tables and statistics (copies of the env's)
        s = env.sampler
        self.scfg = s.cfg
        self.seg_offset = long(s.seg_offset_np)
        self.seg_motion = torch.repeat_interleave(
            torch.arange(s.num_motions, device=dev), self.seg_offset[1:] - self.seg_offset[:-1]
        )
        self.seg_start, self.seg_len = t(s.seg_start), t(s.seg_len)
        names = ("seg_fail_win", "seg_visit_win", "seg_fail", "seg_visit", "mot_fail_win", "mot_ep_win")
        names += ("mot_fail", "mot_ep", "seg_cdf", "mot_cdf", "world_clip", "world_start_seg")
        for n in names:
            setattr(self, n, t(getattr(s, n)).clone())
        self.sampler_steps = 0
        # task state of the twin's own episodes
        for n in (
            "clip_id",
            "motion_time",
            "world_duration",
            "episode_length_buf",
            "actions",
            "last_actions",
        ):
            setattr(self, n, getattr(env, n).clone())
        self.default_joint_pos = env.default_joint_pos.clone()
        self.clip_durations = env.clip_durations
        self.push_timer = t(env.randomizer.push_timer).clone()
        self.origin = t(env.origin)
        self.step_count = 0

    def set_reward_config(self, cfg: RewardConfig) -> None:
        if cfg.balance_shape not in BALANCE_SHAPES:
            raise ValueError(f"balance_shape must be one of {BALANCE_SHAPES}")
        self.reward_cfg = cfg
        self.reward_weights = torch.as_tensor(cfg.weights(), dtype=torch.float32, device=self.device)
        lo, hi = soft_joint_limits(self.env.sim.mjm, cfg.soft_limit_factor)
        self.soft_lower = torch.as_tensor(lo, dtype=torch.float32, device=self.device)
        self.soft_upper = torch.as_tensor(hi, dtype=torch.float32, device=self.device)

    # -------------------------------------------------------------------------- measurements
    def body_velocities(self, xpos: T, subtree_com: T, cvel: T) -> tuple[T, T]:
        """(N, 31, 3) body-origin linear and angular velocity, world frame (single tree at body 1)."""
        ang = cvel[..., :3]
        return cvel[..., 3:] + cross(ang, xpos - subtree_com[:, self.root_col]), ang.clone()

    def com(self, body_mass: T, xipos: T) -> T:
        """(N, 3) mass-weighted mean of the robot bodies' CoMs (body_mass rows 1 or N)."""
        m = body_mass[:, 1:]
        return (m.unsqueeze(-1) * xipos[:, 1:]).sum(1) / m.sum(1, keepdim=True).clamp_min(1e-9)

    def contacts(self, com: T, body_lin_vel: T) -> dict[str, T]:
        """Foot forces/contact/slip, CoP, body forces and undesired-contact count (kernels.contacts)."""
        n, njmax = self.qpos.shape[0], self.efc_force.shape[1]
        dim, adr = self.c_dim.long(), self.c_efc_address[:, 0].long()
        nslot = dim.shape[0]
        active = torch.arange(nslot, device=self.device) < self.nacon[0]
        w = self.c_worldid.long().clamp(0, n - 1)
        nrow = torch.where(dim > 1, 2 * (dim - 1), 1)
        k = torch.arange(self.max_rows, device=self.device)
        rows = adr.unsqueeze(1) + k
        ok = (k < nrow.unsqueeze(1)) & (rows < njmax) & (adr >= 0).unsqueeze(1)
        f = self.efc_force[w.unsqueeze(1), rows.clamp(0, njmax - 1)]
        fn = torch.where(ok, f, 0.0).sum(1)
        g0, g1 = self.c_geom[:, 0].long(), self.c_geom[:, 1].long()
        valid = active & (fn > 0.0) & (g0 >= 0) & (g1 >= 0)
        fn = torch.where(valid, fn, 0.0)
        g0, g1 = g0.clamp_min(0), g1.clamp_min(0)
        foot = torch.where(
            g1 == self.floor, self.geom_foot[g0], torch.where(g0 == self.floor, self.geom_foot[g1], -1)
        )
        on_floor = foot >= 0
        ffn = torch.where(on_floor, fn, 0.0)
        foot_force = torch.zeros(n * 2, device=self.device).index_add_(0, w * 2 + foot.clamp_min(0), ffn)
        foot_force = foot_force.view(n, 2)
        moment = torch.zeros(n, 3, device=self.device).index_add_(0, w, ffn.unsqueeze(1) * self.c_pos)
        b0, b1 = self.geom_body[g0], self.geom_body[g1]
        keep = ~((b0 < 0) | (b1 < 0)) if self.contact_cfg.self_only else torch.ones_like(valid)
        nb = robot.NUM_BODIES
        body_force = torch.zeros(n * nb, device=self.device)
        body_force.index_add_(0, w * nb + b0.clamp_min(0), torch.where(keep & (b0 >= 0), fn, 0.0))
        body_force.index_add_(
            0, w * nb + b1.clamp_min(0), torch.where(keep & (b1 >= 0) & (b1 != b0), fn, 0.0)
        )
        body_force = body_force.view(n, nb)

        foot_contact = (foot_force > self.contact_cfg.force_threshold).float()
        v = body_lin_vel[:, self.foot_cols, :2]
        foot_slip = foot_contact * v.norm(dim=-1)
        total = foot_force.sum(1, keepdim=True)
        has = total > 1e-6
        floor_z = self.geom_xpos[:, self.floor, 2:3]
        xy = torch.where(has, moment[:, :2] / total.clamp_min(1e-6), com[:, :2])
        undesired = (body_force[:, self.undesired] > self.contact_cfg.undesired_threshold).sum(1).float()
        return dict(
            foot_force=foot_force, foot_contact=foot_contact, foot_slip=foot_slip,
            cop=torch.cat((xy, floor_z), 1), cop_valid=has.squeeze(1).float(), body_force=body_force,
            undesired_count=undesired,
        )  # fmt: skip

    def reference(self, clip_id: T, time: T, origin: T, xpos: T, xquat: T) -> dict[str, T]:
        """Interpolated reference and anchor-relative targets (kernels.reference)."""
        m, c = self.motion, clip_id.long()
        last = m.clip_length[c] - 1
        s = torch.minimum((time * self.fps).clamp_min(0.0), last.float())
        i0 = torch.minimum(torch.floor(s).long(), last)
        i1 = torch.minimum(i0 + 1, last)
        a = (s - i0.float()).clamp(0.0, 1.0)
        f0, f1 = m.clip_start[c] + i0, m.clip_start[c] + i1

        def lerp(x: T) -> T:
            x0, x1 = x[f0], x[f1]
            return x0 + a.view(-1, *([1] * (x0.dim() - 1))) * (x1 - x0)

        o = origin.unsqueeze(1)
        pos = lerp(m.body_pos_w) + o
        quat = qslerp(m.body_quat_w[f0], m.body_quat_w[f1], a.unsqueeze(1).expand(-1, pos.shape[1]))
        ref_pa, ref_qa = pos[:, ANCHOR], quat[:, ANCHOR]
        pa, qa = xpos[:, ANCHOR + 1], xquat[:, ANCHOR + 1]
        dq = yaw_quat(qmul(qa, qconj(ref_qa)))
        dp = torch.cat((pa[:, :2], ref_pa[:, 2:]), 1)
        rel_pos = dp.unsqueeze(1) + qrot(dq.unsqueeze(1), pos - ref_pa.unsqueeze(1))
        return dict(
            joint_pos=lerp(m.joint_pos), joint_vel=lerp(m.joint_vel), body_pos_w=pos, body_quat_w=quat,
            body_lin_vel_w=lerp(m.body_lin_vel_w), body_ang_vel_w=lerp(m.body_ang_vel_w),
            com_w=lerp(m.com_w) + origin, cop_w=lerp(m.cop_w) + origin, contact=lerp(m.contact),
            body_pos_relative_w=rel_pos, body_quat_relative_w=qmul(dq.unsqueeze(1), quat), yaw_delta=dq,
            anchor_pos_b=qrot_inv(qa, ref_pa - pa), anchor_quat_b=qmul(qconj(qa), ref_qa),
        )  # fmt: skip

    def measure(self) -> dict[str, T]:
        """Body velocities, CoM, contacts and reference for the current sim state (TrackingEnv._measure)."""
        lin, ang = self.body_velocities(self.xpos, self.subtree_com, self.cvel)
        com = self.com(self.body_mass, self.xipos)
        out = dict(body_lin_vel=lin, body_ang_vel=ang, com=com, **self.contacts(com, lin))
        out["ref"] = self.reference(self.clip_id, self.motion_time, self.origin, self.xpos, self.xquat)
        return out

    # -------------------------------------------------------------------------- terminations
    def terminations(
        self, qpos: T, qvel: T, xpos: T, xquat: T, ref: dict, episode_length: T, max_episode_length: int,
        time: T, clip_duration: T,
    ) -> dict[str, T]:  # fmt: skip
        """terminated / time_out / nonfinite (N,) bool and reason (N,) int32 (kernels.terminations)."""
        c = self.term_cfg
        finite = torch.isfinite(qpos).all(1) & torch.isfinite(qvel).all(1)
        p_root, p_ref = xpos[:, ROOT + 1], ref["body_pos_w"][:, ROOT]
        bits = torch.zeros_like(finite, dtype=torch.int32)
        if c.root_height is not None:
            bits |= ((p_root[:, 2] - p_ref[:, 2]).abs() > c.root_height).int()
        if c.anchor_gravity is not None:
            gz = lambda q: qrot_inv(q, self.gravity.expand(q.shape[0], 3))[:, 2]  # noqa: E731
            err = (gz(ref["body_quat_w"][:, ANCHOR]) - gz(xquat[:, ANCHOR + 1])).abs()
            bits |= (err > c.anchor_gravity).int() << 1
        if c.ee_height is not None:
            err = (xpos[:, self.ee + 1, 2] - ref["body_pos_relative_w"][:, self.ee, 2]).abs().amax(1)
            bits |= (err > c.ee_height).int() << 2
        if c.root_pos is not None:
            bits |= ((p_root - p_ref).norm(dim=-1) > c.root_pos).int() << 3
        bits = torch.where(finite, bits, 16)
        failed = bits != 0
        out_of_time = torch.zeros_like(failed)
        if c.time_out_at_clip_end:
            out_of_time |= time >= clip_duration - 0.5 * self.dt
        if max_episode_length > 0:
            out_of_time |= episode_length >= max_episode_length
        return dict(terminated=failed, time_out=out_of_time & ~failed, nonfinite=bits == 16, reason=bits)

    # -------------------------------------------------------------------------- rewards
    def rewards(
        self, qpos: T, xpos: T, xquat: T, body_lin_vel: T, body_ang_vel: T, com: T, cop: T, foot_contact: T,
        undesired_count: T, actions: T, last_actions: T, terminated: T, ref: dict,
    ) -> dict[str, T]:  # fmt: skip
        """reward (N,), terms (N, NUM_TERMS) = weight·dt·value in REWARD_TERMS order, w_track (N,)."""
        p, tb = self.reward_cfg, self.tracked

        def gauss(err_sq: T, sigma: float) -> T:
            return torch.exp(-err_sq / (sigma * sigma))

        def sq(x: T) -> T:
            return (x * x).sum(-1)

        if p.com_aware:
            d_ref = horizontal_distance(ref["com_w"], ref["cop_w"])
            wt = torch.exp(-(d_ref - p.track_tau).clamp_min(0.0) / p.track_kappa).clamp(p.track_w_min, 1.0)
        else:
            wt = torch.ones(qpos.shape[0], device=self.device)
        q = qpos[:, 7:]
        rb = tb + 1
        ori_err = qlog(qmul(ref["body_quat_relative_w"][:, tb], qconj(xquat[:, rb])))
        qa, ref_qa = xquat[:, ANCHOR + 1], ref["body_quat_w"][:, ANCHOR]
        e = (horizontal_distance(com, cop) - p.balance_margin).clamp_min(0.0)
        s2 = p.balance_scale**2
        if p.balance_shape == "gaussian":
            balance = 1.0 - torch.exp(-e * e / s2)
        else:
            balance = torch.exp(-e / s2)
            balance = 1.0 - balance if p.balance_shape == "exp" else balance
        by_name = dict(
            joint_pos=gauss(((ref["joint_pos"] - q) ** 2).mean(1), p.sigma_joint_pos),
            body_pos=gauss(sq(ref["body_pos_relative_w"][:, tb] - xpos[:, rb]).mean(1), p.sigma_body_pos),
            body_ori=gauss(sq(ori_err).mean(1), p.sigma_body_ori),
            body_lin_vel=gauss(sq(ref["body_lin_vel_w"][:, tb] - body_lin_vel[:, rb]).mean(1),
                               p.sigma_body_lin_vel),
            body_ang_vel=gauss(sq(ref["body_ang_vel_w"][:, tb] - body_ang_vel[:, rb]).mean(1),
                               p.sigma_body_ang_vel),
            anchor_pos=gauss(sq(ref["body_pos_w"][:, ANCHOR] - xpos[:, ANCHOR + 1]), p.sigma_anchor_pos),
            anchor_ori=gauss(sq(qlog(qmul(ref_qa, qconj(qa)))), p.sigma_anchor_ori),
            contact_mask=1.0 - 0.5 * (foot_contact - ref["contact"]).abs().sum(1),
            action_rate=sq(actions - last_actions),
            undesired_contacts=undesired_count,
            balance=balance,
            termination=terminated.float(),
            joint_limits=((self.soft_lower - q).clamp_min(0.0) + (q - self.soft_upper).clamp_min(0.0)).sum(1),
        )  # fmt: skip
        # as the kernel: columns in REWARD_TABLE order, w_track on the rows that declare it
        values = [wt * by_name[t.name] if t.w_track else by_name[t.name] for t in REWARD_TABLE]
        terms = torch.stack(values, 1) * self.reward_weights
        return dict(reward=terms.sum(1), terms=terms, w_track=wt)

    # -------------------------------------------------------------------------- observations
    def _keypoint_diff(self, xpos: T, xquat: T, ref: dict, bodies: T) -> T:
        rp, rq = ref["body_pos_w"], ref["body_quat_w"][:, :1]
        r = in_heading(rq, rp[:, bodies], rp[:, :1])
        b = in_heading(xquat[:, 1:2], xpos[:, bodies + 1], xpos[:, 1:2])
        return (r - b).flatten(1)

    def actor_obs(
        self, qpos: T, qvel: T, xpos: T, xquat: T, body_lin_vel: T, body_ang_vel: T, last_action: T,
        default_joint_pos: T, ref: dict, noise: bool = False,
    ) -> T:  # fmt: skip
        """(N, 286) ACTOR_LAYOUT rows; ``noise`` adds U[−a, a] per column (ObsNoiseConfig)."""
        q_root, q_anchor = xquat[:, 1], xquat[:, ANCHOR + 1]
        rq0 = ref["body_quat_w"][:, 0]
        g = self.gravity.expand(q_root.shape[0], 3)
        parts = (
            qrot_inv(q_root, body_lin_vel[:, 1]),
            qrot_inv(q_root, body_ang_vel[:, 1]),
            qrot_inv(q_anchor, ref["body_pos_w"][:, ANCHOR] - xpos[:, ANCHOR + 1]),
            rot6d(qmul(qconj(q_anchor), ref["body_quat_w"][:, ANCHOR])),
            qrot_inv(q_root, g),
            qpos[:, 7:] - default_joint_pos,
            qvel[:, 6:],
            last_action,
            ref["joint_pos"],
            ref["joint_vel"],
            self._keypoint_diff(xpos, xquat, ref, self.keypoints),
            qrot_inv(rq0, ref["body_lin_vel_w"][:, 0]),
            qrot_inv(rq0, ref["body_ang_vel_w"][:, 0]),
            in_heading(rq0, ref["com_w"], ref["body_pos_w"][:, 0]),
            in_heading(rq0, ref["cop_w"], ref["body_pos_w"][:, 0]),
        )
        out = torch.cat(parts, 1)
        if noise:
            out = out + (2.0 * torch.rand_like(out) - 1.0) * self.noise_scale
        return out

    def critic_obs(self, actor: T, xpos: T, xquat: T, com: T, cop: T, contact: T, ref: dict) -> T:
        """(N, 489) CRITIC_LAYOUT rows from the noise-free actor rows plus the privileged terms."""
        q_root, p_root = xquat[:, 1:2], xpos[:, 1:2]
        tb = self.tracked
        parts = (
            actor,
            contact,
            in_heading(q_root[:, 0], com, p_root[:, 0]),
            in_heading(q_root[:, 0], cop, p_root[:, 0]),
            qrot_inv(q_root, xpos[:, tb + 1] - p_root).flatten(1),
            rot6d(qmul(qconj(q_root), xquat[:, tb + 1])).flatten(1),
            self._keypoint_diff(xpos, xquat, ref, tb),
            ref["contact"],
        )
        return torch.cat(parts, 1)

    # -------------------------------------------------------------------------- randomisation
    def push(self, qpos: T, qvel: T) -> T:
        """Count push timers down; kick expired worlds' root velocity (world frame) in place."""
        c, n = self.rand_cfg, qpos.shape[0]
        if not c.pushes:
            return torch.zeros(n, dtype=torch.int32, device=self.device)
        t = self.push_timer - self.dt
        hit = (t <= 0.0).unsqueeze(1)
        dv = uniform(*self.box["push_lin_vel"], (n, 3), self.device)
        dw = uniform(*self.box["push_ang_vel"], (n, 3), self.device)
        rearm = uniform(*c.push_interval_s, (n,), self.device)
        self.push_timer = torch.where(hit[:, 0], t + rearm, t)
        dw_body = qrot_inv(qnormalize(qpos[:, 3:7]), dw)
        qvel[:, :6] += torch.where(hit, torch.cat((dv, dw_body), 1), 0.0)
        return hit[:, 0].int()

    def randomize_contacts(self, mask: T) -> None:
        c, n, g = self.rand_cfg, mask.shape[0], self.foot_geoms
        mu_s = uniform(*c.static_friction, (n,), self.device)
        mu_d = uniform(*c.dynamic_friction, (n,), self.device)
        e = uniform(*c.restitution, (n,), self.device)
        mu = (torch.minimum(mu_s, mu_d), mu_s, mu_d)[self.friction_mode]
        ln = torch.log(e.clamp_min(1e-30))
        zeta = torch.where(e > 1e-30, -ln / torch.sqrt(math.pi**2 + ln * ln), 1.0)
        m = mask.unsqueeze(1)
        self.geom_friction[:, g, 0] = torch.where(m, mu.unsqueeze(1), self.geom_friction[:, g, 0])
        self.geom_solref[:, g, 1] = torch.where(m, zeta.unsqueeze(1), self.geom_solref[:, g, 1])

    def reset_state(self, mask: T, ref: dict, qpos: T, qvel: T, noise: bool = True) -> None:
        """Masked qpos/qvel rows from the reference pelvis and joints plus uniform noise, in place."""
        c, n, dev = self.rand_cfg, mask.shape[0], self.device

        def u3(name: str) -> T:
            return uniform(*self.box[name], (n, 3), dev) if noise else torch.zeros(n, 3, device=dev)

        dp, rpy, dv, dw = (u3(k) for k in ("reset_pos", "reset_rpy", "reset_lin_vel", "reset_ang_vel"))
        q = qnormalize(qmul(quat_from_rpy(rpy), ref["body_quat_w"][:, 0]))
        dj = uniform(*c.reset_joint_pos, (n, robot.NUM_JOINTS), dev) if noise else 0.0
        joints = torch.minimum(torch.maximum(ref["joint_pos"] + dj, self.joint_lo), self.joint_hi)
        new_qpos = torch.cat((ref["body_pos_w"][:, 0] + dp, q, joints), 1)
        om = qrot_inv(q, ref["body_ang_vel_w"][:, 0] + dw)
        new_qvel = torch.cat((ref["body_lin_vel_w"][:, 0] + dv, om, ref["joint_vel"]), 1)
        m = mask.unsqueeze(1)
        torch.where(m, new_qpos, qpos, out=qpos)
        torch.where(m, new_qvel, qvel, out=qvel)

    # -------------------------------------------------------------------------- adaptive sampler
    def sampler_record(self, done: T, failed: T, clip_id: T, motion_time: T) -> None:
        """Visits s0..s1 (difference array + cumsum), failures at s1, episodes per motion."""
        m = clip_id.long()
        off = self.seg_offset[m]
        nseg = self.seg_offset[m + 1] - off
        s1 = torch.minimum(torch.floor(motion_time / self.scfg.segment_s).long().clamp_min(0), nseg - 1)
        s0 = torch.where(
            self.world_clip.long() == m, torch.minimum(self.world_start_seg.clamp_min(0), s1), s1
        )
        df, ff = done.float(), (done & failed).float()
        diff = torch.zeros(self.seg_start.shape[0] + 1, device=self.device)
        diff.index_add_(0, off + s0, df).index_add_(0, off + s1 + 1, -df)
        self.seg_visit_win += diff.cumsum(0)[:-1]
        self.seg_fail_win.index_add_(0, off + s1, ff)
        self.mot_ep_win.index_add_(0, m, df)
        self.mot_fail_win.index_add_(0, m, ff)

    def sampler_update(self) -> None:
        """Smooth the window counts; rebuild the segment and motion CDFs (kernels.sampler)."""
        c, a = self.scfg, self.scfg.alpha
        for n in ("seg_fail", "seg_visit", "mot_fail", "mot_ep"):
            win = getattr(self, f"{n}_win")
            setattr(self, n, (1.0 - a) * getattr(self, n) + a * win)
            win.zero_()
        seg_rate = (self.seg_fail + c.prior_count) / (self.seg_visit + c.prior_count)
        mot_rate = (self.mot_fail + c.prior_count) / (self.mot_ep + c.prior_count)
        sm = self.seg_motion
        total = torch.zeros_like(mot_rate).index_add_(0, sm, seg_rate)[sm]
        nseg = (self.seg_offset[1:] - self.seg_offset[:-1]).float()[sm]
        adaptive = (1.0 - c.segment_uniform) * seg_rate / total.clamp_min(1e-30) + c.segment_uniform / nseg
        p = torch.where(total > 0.0, adaptive, 1.0 / nseg) if c.enabled else 1.0 / nseg
        cum = p.cumsum(0)
        base = torch.cat((cum.new_zeros(1), cum))[self.seg_offset[:-1]][sm]
        cdf = cum - base
        cdf[self.seg_offset[1:] - 1] = 1.0
        self.seg_cdf = cdf
        r64, nm = mot_rate.double(), mot_rate.shape[0]
        t64 = r64.sum()
        pm = (1.0 - c.motion_uniform) * r64 / t64 + c.motion_uniform / nm
        pm = torch.where(t64 > 0, pm, 1.0 / nm) if c.enabled else torch.full_like(r64, 1.0 / nm)
        mcdf = pm.cumsum(0).float()
        mcdf[-1] = 1.0
        self.mot_cdf = mcdf

    def sampler_sample(self, mask: T, clip_out: T, time_out: T) -> None:
        """Motion ~ p_m, segment ~ p_s|m (searchsorted), start time ~ U(segment), masked worlds."""
        u = torch.rand(3, mask.shape[0], device=self.device)
        nm = self.mot_cdf.shape[0]
        m = torch.searchsorted(self.mot_cdf, u[0], right=True).clamp_max(nm - 1)
        key = self.seg_cdf.double() + self.seg_motion.double()  # per-motion CDFs made globally monotone
        lo, hi = self.seg_offset[m], self.seg_offset[m + 1]
        s = torch.searchsorted(key, m.double() + u[1].double(), right=True)
        s = torch.minimum(torch.maximum(s, lo), hi - 1)
        clip_out.copy_(torch.where(mask, m.to(clip_out.dtype), clip_out))
        time_out.copy_(torch.where(mask, self.seg_start[s] + u[2] * self.seg_len[s], time_out))
        self.world_clip = torch.where(mask, m.to(self.world_clip.dtype), self.world_clip)
        self.world_start_seg = torch.where(
            mask, (s - lo).to(self.world_start_seg.dtype), self.world_start_seg
        )

    # -------------------------------------------------------------------------- per-step sequence
    def reset(self, mask: T, failed: T) -> dict[str, T]:
        """Reset path of ``TrackingEnv._reset_masked(record=True)`` minus mujoco-warp's kinematics."""
        self.sampler_record(mask, failed, self.clip_id, self.motion_time)
        self.sampler_sample(mask, self.clip_id, self.motion_time)
        self.world_duration = self.clip_durations[self.clip_id.long()]
        keep = (~mask).unsqueeze(1)
        self.episode_length_buf = self.episode_length_buf * ~mask
        self.actions, self.last_actions = self.actions * keep, self.last_actions * keep
        if self.env.cfg.randomize:
            c, n = self.rand_cfg, mask.shape[0]
            self.randomize_contacts(mask)
            jp = self.nominal_joint_pos + uniform(*c.default_joint_offset, (n, robot.NUM_JOINTS), self.device)
            self.default_joint_pos = torch.where(keep, self.default_joint_pos, jp)
            self.push_timer = torch.where(
                mask, uniform(*c.push_interval_s, (n,), self.device), self.push_timer
            )
        ref = self.reference(self.clip_id, self.motion_time, self.origin, self.xpos, self.xquat)
        self.reset_state(mask, ref, self.qpos, self.qvel, noise=self.env.cfg.randomize)
        lin, ang = self.body_velocities(self.xpos, self.subtree_com, self.cvel)
        com = self.com(self.body_mass, self.xipos)
        ref = self.reference(self.clip_id, self.motion_time, self.origin, self.xpos, self.xquat)
        return dict(body_lin_vel=lin, body_ang_vel=ang, com=com, ref=ref)

    def step_task(self, actions: T, reset_mask: T | None = None) -> dict[str, T]:
        """All task computation of one env step after the physics (plus the pre-physics push).

        ``reset_mask`` (N,) bool replaces the step's ``dones`` as the worlds to reset (benchmarks
        use a fixed fraction); None resets the finished worlds, as the env does.
        """
        self.last_actions, self.actions = self.actions, actions
        self.push(self.qpos, self.qvel)
        self.step_count += 1
        self.episode_length_buf = self.episode_length_buf + 1
        self.motion_time = self.motion_time + self.dt
        m = self.measure()
        ref = m["ref"]
        term = self.terminations(
            self.qpos, self.qvel, self.xpos, self.xquat, ref, self.episode_length_buf,
            self.env.max_episode_length, self.motion_time, self.world_duration,
        )  # fmt: skip
        rew = self.rewards(
            self.qpos, self.xpos, self.xquat, m["body_lin_vel"], m["body_ang_vel"], m["com"], m["cop"],
            m["foot_contact"], m["undesired_count"], self.actions, self.last_actions, term["terminated"], ref,
        )  # fmt: skip
        dones = term["terminated"] | term["time_out"]
        mask = dones if reset_mask is None else reset_mask
        k = self.reset(mask, term["terminated"])
        self.sampler_steps += 1
        if self.sampler_steps % max(1, self.scfg.update_every) == 0:
            self.sampler_update()
        actor = self.actor_obs(
            self.qpos, self.qvel, self.xpos, self.xquat, k["body_lin_vel"], k["body_ang_vel"], self.actions,
            self.default_joint_pos, k["ref"],
        )  # fmt: skip
        critic = self.critic_obs(
            actor, self.xpos, self.xquat, k["com"], m["cop"], m["foot_contact"], k["ref"]
        )
        if self.env.cfg.obs_noise:
            actor = actor + (2.0 * torch.rand_like(actor) - 1.0) * self.noise_scale
        return dict(policy=actor, critic=critic, reward=rew["reward"], dones=dones, **term)
