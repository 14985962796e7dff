"""Contact quantities per world: foot normal forces and contact mask, CoP, foot slip, undesired contacts.

Reads mujoco-warp's contact slots (``data.contact``, ``data.nacon``) and constraint forces
(``data.efc.force``, (nworld, njmax)). The scene uses pyramidal friction cones: the normal force of
a contact is the sum of its pyramid-edge forces, rows ``efc_address[c, 0] .. + 2·(dim−1)`` (one row
for a frictionless condim-1 contact). Adhesion is not modelled in the scene and ignored.

Two kernels: one over contact slots accumulates with atomics into per-world buffers (zeroed first
by the launcher), one over worlds derives the outputs:

- ``foot_force`` (nworld, 2) N: foot–floor normal force of the left/right foot, where a foot is any
  geom of its ankle-roll body and the floor is the geom ``floor``.
- ``foot_contact`` (nworld, 2) 0/1: ``foot_force > force_threshold`` (default 5 N: a resting foot
  carries ~170 N, contact-solver noise of a hovering foot stays well below 5 N).
- ``cop`` (nworld,) vec3 m, world frame: normal-force-weighted mean of the foot–floor contact
  points, z set to the floor height; with no foot–floor force (flight, fall) it is the ground
  projection of the CoM passed in and ``cop_valid`` is 0.
- ``foot_slip`` (nworld, 2) m/s: horizontal speed of the foot body origin while the foot is in
  contact (``foot_contact``), else 0.
- ``body_force`` (nworld, 30) N: total contact normal force on each robot body (our body index b =
  MuJoCo body id − 1), over contacts with the floor and with other robot bodies (``self_only``
  keeps robot–robot contacts only).
- ``undesired_count`` (nworld,) float32: number of bodies other than the feet and hands
  (``robot.END_EFFECTOR_BODIES``) with ``body_force > undesired_threshold`` (1 N).
"""

from __future__ import annotations

import mujoco
import numpy as np
import warp as wp

from fast_warp import robot
from fast_warp.sim.scene import FLOOR_NAME


@wp.func
def contact_normal_force(
    efc_force: wp.array2d(dtype=float), worldid: int, efc_adr: int, dim: int, njmax: int
) -> float:
    """Normal force (N) of one contact from its pyramidal rows: Σ of the 2·(dim−1) edges (1 row if dim 1)."""
    if efc_adr < 0:
        return 0.0
    nrow = 1
    if dim > 1:
        nrow = 2 * (dim - 1)
    f = wp.float32(0.0)
    for i in range(nrow):
        r = efc_adr + i
        if r < njmax:
            f += efc_force[worldid, r]
    return f


@wp.kernel
def contact_accumulate_kernel(
    # model tables
    geom_foot: wp.array(dtype=int),
    geom_body: wp.array(dtype=int),
    floor_geom: int,
    self_only: int,
    njmax: int,
    # mujoco-warp data
    nacon: wp.array(dtype=int),
    contact_pos: wp.array(dtype=wp.vec3),
    contact_geom: wp.array(dtype=wp.vec2i),
    contact_worldid: wp.array(dtype=int),
    contact_efc_address: wp.array2d(dtype=int),
    contact_dim: wp.array(dtype=int),
    efc_force: wp.array2d(dtype=float),
    # out (accumulated)
    foot_force: wp.array2d(dtype=float),
    cop_moment: wp.array(dtype=wp.vec3),
    body_force: wp.array2d(dtype=float),
):
    """Per contact slot: atomically add foot–floor normal forces, CoP moments and body forces.

    The per-world accumulators ``foot_force``, ``cop_moment`` and ``body_force`` must be zeroed first.
    """
    c = wp.tid()
    if c >= nacon[0]:
        return
    w = contact_worldid[c]
    fn = contact_normal_force(efc_force, w, contact_efc_address[c, 0], contact_dim[c], njmax)
    if fn <= 0.0:
        return
    g0 = contact_geom[c][0]
    g1 = contact_geom[c][1]
    if g0 < 0 or g1 < 0:
        return  # flex contact: not in this scene

    foot = wp.int32(-1)
    if g1 == floor_geom:
        foot = geom_foot[g0]
    elif g0 == floor_geom:
        foot = geom_foot[g1]
    if foot >= 0:
        wp.atomic_add(foot_force, w, foot, fn)
        wp.atomic_add(cop_moment, w, fn * contact_pos[c])

    b0 = geom_body[g0]
    b1 = geom_body[g1]
    if self_only != 0 and (b0 < 0 or b1 < 0):
        return
    if b0 >= 0:
        wp.atomic_add(body_force, w, b0, fn)
    if b1 >= 0 and b1 != b0:
        wp.atomic_add(body_force, w, b1, fn)


@wp.func
def center_of_pressure(moment: wp.vec3, total_force: float, com: wp.vec3, floor_z: float) -> wp.vec3:
    """CoP = Σ f·p / Σ f with z on the floor; the CoM's ground projection when Σ f is ~0."""
    if total_force > 1.0e-6:
        p = moment / total_force
        return wp.vec3(p[0], p[1], floor_z)
    return wp.vec3(com[0], com[1], floor_z)


@wp.kernel
def contact_world_kernel(
    foot_body: wp.array(dtype=int),
    undesired_body: wp.array(dtype=int),
    floor_geom: int,
    force_threshold: float,
    undesired_threshold: float,
    geom_xpos: wp.array2d(dtype=wp.vec3),
    com: wp.array(dtype=wp.vec3),
    body_lin_vel: wp.array2d(dtype=wp.vec3),
    foot_force: wp.array2d(dtype=float),
    cop_moment: wp.array(dtype=wp.vec3),
    body_force: wp.array2d(dtype=float),
    # out
    foot_contact: wp.array2d(dtype=float),
    foot_slip: wp.array2d(dtype=float),
    cop: wp.array(dtype=wp.vec3),
    cop_valid: wp.array(dtype=float),
    undesired_count: wp.array(dtype=float),
):
    """Per world: foot contact mask, foot slip, CoP and undesired-contact count from the accumulators."""
    w = wp.tid()
    total = wp.float32(0.0)
    for f in range(2):
        ff = foot_force[w, f]
        total += ff
        on = wp.float32(0.0)
        if ff > force_threshold:
            on = 1.0
        foot_contact[w, f] = on
        v = body_lin_vel[w, foot_body[f] + 1]  # 31 columns, world first
        foot_slip[w, f] = on * wp.sqrt(v[0] * v[0] + v[1] * v[1])
    floor_z = geom_xpos[w, floor_geom][2]
    cop[w] = center_of_pressure(cop_moment[w], total, com[w], floor_z)
    valid = wp.float32(0.0)
    if total > 1.0e-6:
        valid = 1.0
    cop_valid[w] = valid
    n = wp.float32(0.0)
    for i in range(undesired_body.shape[0]):
        if body_force[w, undesired_body[i]] > undesired_threshold:
            n += 1.0
    undesired_count[w] = n


def contact_tables(mjm: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray, int]:
    """(geom_foot, geom_body, floor_geom): per geom its foot (0 left, 1 right, −1 none) and robot body
    index (MuJoCo body id − 1, −1 for world geoms), and the floor geom id."""
    feet = [mjm.body(n).id for n in robot.FEET_BODIES]
    bodyid = np.asarray(mjm.geom_bodyid)
    geom_foot = np.full(mjm.ngeom, -1, np.int32)
    for f, fid in enumerate(feet):
        geom_foot[bodyid == fid] = f
    geom_body = (bodyid - 1).astype(np.int32)  # world body 0 → −1
    floor = mujoco.mj_name2id(mjm, mujoco.mjtObj.mjOBJ_GEOM, FLOOR_NAME)
    if floor < 0:
        raise ValueError(f"scene has no geom named {FLOOR_NAME!r}")
    return geom_foot, geom_body, int(floor)


class ContactSensor:
    """Per-world contact quantities with preallocated outputs (see module docstring for each array).

    ``compute(data, com, body_lin_vel)`` launches two kernels and no host sync; the output arrays
    (``foot_force``, ``foot_contact``, ``foot_slip``, ``cop``, ``cop_valid``, ``body_force``,
    ``undesired_count``) are overwritten in place each call.
    """

    def __init__(
        self,
        mjm: mujoco.MjModel,
        nworld: int,
        device: wp.context.Devicelike = None,
        force_threshold: float = 5.0,
        undesired_threshold: float = 1.0,
        self_only: bool = False,
    ):
        self.device = wp.get_device(device)
        self.force_threshold = float(force_threshold)
        self.undesired_threshold = float(undesired_threshold)
        self.self_only = bool(self_only)
        geom_foot, geom_body, self.floor_geom = contact_tables(mjm)
        ee = robot.END_EFFECTOR_BODIES
        undesired = [b for b in range(robot.NUM_BODIES) if robot.BODY_NAMES[b] not in ee]
        with wp.ScopedDevice(self.device):
            self.geom_foot = wp.array(geom_foot, dtype=int)
            self.geom_body = wp.array(geom_body, dtype=int)
            self.foot_body = wp.array(robot.body_indices(robot.FEET_BODIES), dtype=int)
            self.undesired_body = wp.array(np.array(undesired, np.int32), dtype=int)
            self.foot_force = wp.zeros((nworld, 2), dtype=float)
            self.cop_moment = wp.zeros(nworld, dtype=wp.vec3)
            self.body_force = wp.zeros((nworld, robot.NUM_BODIES), dtype=float)
            self.foot_contact = wp.zeros((nworld, 2), dtype=float)
            self.foot_slip = wp.zeros((nworld, 2), dtype=float)
            self.cop = wp.zeros(nworld, dtype=wp.vec3)
            self.cop_valid = wp.zeros(nworld, dtype=float)
            self.undesired_count = wp.zeros(nworld, dtype=float)

    def compute(self, data, com: wp.array, body_lin_vel: wp.array) -> None:
        """Update all outputs from a mujoco-warp ``Data``.

        Args:
            data: mujoco_warp Data (contacts and ``efc.force`` of its last constraint solve).
            com: (nworld,) vec3, robot CoM, world frame (``kernels.com.compute_com``).
            body_lin_vel: (nworld, 31) vec3, body-origin velocities (``kernels.body_state``).
        """
        c = data.contact
        self.compute_from_arrays(
            data.nacon, c.pos, c.geom, c.worldid, c.efc_address, c.dim, data.efc.force, data.geom_xpos,
            com, body_lin_vel,
        )  # fmt: skip

    def compute_from_arrays(
        self,
        nacon: wp.array,
        contact_pos: wp.array,
        contact_geom: wp.array,
        contact_worldid: wp.array,
        contact_efc_address: wp.array,
        contact_dim: wp.array,
        efc_force: wp.array,
        geom_xpos: wp.array,
        com: wp.array,
        body_lin_vel: wp.array,
    ) -> None:
        """Same as ``compute`` from the raw arrays: nacon (1,) int32; contact_pos (naconmax,) vec3;
        contact_geom (naconmax,) vec2i; contact_worldid, contact_dim (naconmax,) int32;
        contact_efc_address (naconmax, ≥1) int32; efc_force (nworld, njmax) float32;
        geom_xpos (nworld, ngeom) vec3."""
        self.foot_force.zero_()
        self.cop_moment.zero_()
        self.body_force.zero_()
        wp.launch(
            contact_accumulate_kernel,
            dim=contact_pos.shape[0],
            inputs=[
                self.geom_foot,
                self.geom_body,
                self.floor_geom,
                int(self.self_only),
                efc_force.shape[1],
                nacon,
                contact_pos,
                contact_geom,
                contact_worldid,
                contact_efc_address,
                contact_dim,
                efc_force,
            ],  # fmt: skip
            outputs=[self.foot_force, self.cop_moment, self.body_force],
            device=self.device,
        )
        wp.launch(
            contact_world_kernel,
            dim=self.cop.shape[0],
            inputs=[
                self.foot_body,
                self.undesired_body,
                self.floor_geom,
                self.force_threshold,
                self.undesired_threshold,
                geom_xpos,
                com,
                body_lin_vel,
                self.foot_force,
                self.cop_moment,
                self.body_force,
            ],  # fmt: skip
            outputs=[self.foot_contact, self.foot_slip, self.cop, self.cop_valid, self.undesired_count],
            device=self.device,
        )
