"""Forward kinematics of what the task reads, one thread per world (mujoco-warp's three passes in one launch).

``body_kinematics(m, d)`` writes the fields that ``mjw.kinematics`` + ``mjw.com_pos`` +
``mjw.com_vel`` write and the task kernels read after a step (observations, body velocities, CoM,
reference-relative targets), with mujoco-warp's conventions and arithmetic:

* body frames ``xpos``, ``xquat`` (wxyz, normalised) and joint frames ``xanchor``, ``xaxis``;
* body CoMs ``xipos = xpos + R(xquat)·body_ipos`` (per-world ``body_ipos``: the randomised torso CoM);
* ``subtree_com[b] = Σ_{c ∈ subtree(b)} m_c·xipos_c / body_subtreemass[b]`` (body 0: the whole robot);
* ``cvel[b] = [ω, v]``: spatial velocity in world axes with the linear part at the subtree CoM of
  the body's tree root, ``cvel[parent] + Σ cdof·qvel`` over the body's dofs, where a hinge's
  ``cdof = [a, a × (subtree_com[root] − xanchor)]`` (a = world axis), a slide's ``[0, a]``, a free
  joint's translations ``[0, e_k]`` and rotations ``[r_k, r_k × (subtree_com[root] − xpos)]``
  (r_k: body axis k in world axes), exactly as mujoco-warp's ``_cdof``/``_comvel_branch``.

Not written (stale until the next ``mjw.step``, whose forward recomputes every field from qpos
before anything reads it): ``xmat``, ``ximat``, geom/site/camera frames, ``cinert``, ``cdof``,
``cdof_dot``. Only free, hinge and slide joints and no mocap bodies (the G1: free root + 29
hinges); ``check_supported`` refuses others.

Why: the env needs the kinematics of the post-step state for every world every step (after
``mjw.step`` Data holds the kinematics of the last substep's *start*), and again for the worlds a
reset moved (``mask``: the others exit at once and keep their rows), but mujoco-warp's three
calls are 23 launches for the G1 (over world × body, geom, site, tree level) writing many fields
the task never reads. One thread per world walks the tree serially (MuJoCo numbers parents before children):
forward for poses, backward for the subtree CoMs, forward for velocities. Sums run in a fixed
order, so the result is run-to-run deterministic (mujoco-warp's subtree sums use atomics).
"""

from __future__ import annotations

import mujoco
import numpy as np
import warp as wp

from fast_warp.kernels.quat import quat_mul

FREE = wp.constant(int(mujoco.mjtJoint.mjJNT_FREE))
SLIDE = wp.constant(int(mujoco.mjtJoint.mjJNT_SLIDE))
HINGE = wp.constant(int(mujoco.mjtJoint.mjJNT_HINGE))
SUPPORTED_JOINTS = (
    int(mujoco.mjtJoint.mjJNT_FREE),
    int(mujoco.mjtJoint.mjJNT_SLIDE),
    int(mujoco.mjtJoint.mjJNT_HINGE),
)


# The arithmetic of mujoco_warp._src.math (same operation order, so results agree to the last bit
# wherever the compiler contracts alike): private there, hence copied. (Its quaternion product is
# term for term our quat_mul.)
@wp.func
def _rot_vec_quat(vec: wp.vec3, quat: wp.quat) -> wp.vec3:
    s, u = quat[0], wp.vec3(quat[1], quat[2], quat[3])
    r = 2.0 * (wp.dot(u, vec) * u) + (s * s - wp.dot(u, u)) * vec
    r = r + 2.0 * s * wp.cross(u, vec)
    return r


@wp.func
def _axis_angle_to_quat(axis: wp.vec3, angle: float) -> wp.quat:
    s, c = wp.sin(angle * 0.5), wp.cos(angle * 0.5)
    axis = axis * s
    return wp.quat(c, axis[0], axis[1], axis[2])


@wp.func
def _quat_to_mat(quat: wp.quat) -> wp.mat33:
    q00 = quat[0] * quat[0]
    q01 = quat[0] * quat[1]
    q02 = quat[0] * quat[2]
    q03 = quat[0] * quat[3]
    q11 = quat[1] * quat[1]
    q12 = quat[1] * quat[2]
    q13 = quat[1] * quat[3]
    q22 = quat[2] * quat[2]
    q23 = quat[2] * quat[3]
    q33 = quat[3] * quat[3]
    return wp.mat33(
        q00 + q11 - q22 - q33,
        2.0 * (q12 - q03),
        2.0 * (q13 + q02),
        2.0 * (q12 + q03),
        q00 - q11 + q22 - q33,
        2.0 * (q23 - q01),
        2.0 * (q13 - q02),
        2.0 * (q23 + q01),
        q00 - q11 - q22 + q33,
    )


@wp.kernel
def body_kinematics_kernel(
    # Model:
    qpos0: wp.array2d(dtype=float),
    body_parentid: wp.array(dtype=int),
    body_rootid: wp.array(dtype=int),
    body_jntnum: wp.array(dtype=int),
    body_jntadr: wp.array(dtype=int),
    body_dofadr: wp.array(dtype=int),
    body_pos: wp.array2d(dtype=wp.vec3),
    body_quat: wp.array2d(dtype=wp.quat),
    body_ipos: wp.array2d(dtype=wp.vec3),
    body_mass: wp.array2d(dtype=float),
    body_subtreemass: wp.array2d(dtype=float),
    jnt_type: wp.array(dtype=int),
    jnt_qposadr: wp.array(dtype=int),
    jnt_pos: wp.array2d(dtype=wp.vec3),
    jnt_axis: wp.array2d(dtype=wp.vec3),
    # Data in:
    qpos_in: wp.array2d(dtype=float),
    qvel_in: wp.array2d(dtype=float),
    # Worlds to refresh (masked != 0), else every world:
    mask: wp.array(dtype=wp.bool),
    masked: int,
    # Data out:
    xpos_out: wp.array2d(dtype=wp.vec3),
    xquat_out: wp.array2d(dtype=wp.quat),
    xipos_out: wp.array2d(dtype=wp.vec3),
    xanchor_out: wp.array2d(dtype=wp.vec3),
    xaxis_out: wp.array2d(dtype=wp.vec3),
    subtree_com_out: wp.array2d(dtype=wp.vec3),
    cvel_out: wp.array2d(dtype=wp.spatial_vector),
):
    """Per world: body/joint frames, body CoMs, subtree CoMs and spatial velocities (module docstring).

    A world outside ``mask`` (when ``masked``) returns at once: its Data rows are not written."""
    w = wp.tid()
    if masked != 0 and not mask[w]:
        return
    nbody = body_parentid.shape[0]
    # Batched model arrays are (1, ·) or (nworld, ·): row w % rows, as mujoco-warp reads them.
    jrow = w % jnt_pos.shape[0]
    arow = w % jnt_axis.shape[0]
    mrow = w % body_mass.shape[0]

    # 1) poses, parents first (mujoco-warp _kinematics_branch + _compute_body_inertial_frames);
    #    subtree_com starts as m·xipos, summed in pass 2.
    subtree_com_out[w, 0] = body_mass[mrow, 0] * xipos_out[w, 0]  # the world body: static frames
    for b in range(1, nbody):
        jntadr = body_jntadr[b]
        jntnum = body_jntnum[b]
        xpos = wp.vec3(0.0)
        xquat = wp.quat(1.0, 0.0, 0.0, 0.0)
        free = False
        if jntnum == 1:
            if jnt_type[jntadr] == FREE:
                free = True
                qadr = jnt_qposadr[jntadr]
                xpos = wp.vec3(qpos_in[w, qadr], qpos_in[w, qadr + 1], qpos_in[w, qadr + 2])
                xquat = wp.normalize(
                    wp.quat(
                        qpos_in[w, qadr + 3], qpos_in[w, qadr + 4], qpos_in[w, qadr + 5], qpos_in[w, qadr + 6]
                    )
                )
                xanchor_out[w, jntadr] = xpos
                xaxis_out[w, jntadr] = jnt_axis[arow, jntadr]
        if not free:
            pid = body_parentid[b]
            xpos = body_pos[w % body_pos.shape[0], b]
            xquat = body_quat[w % body_quat.shape[0], b]
            xpos = _rot_vec_quat(xpos, xquat_out[w, pid]) + xpos_out[w, pid]
            xquat = quat_mul(xquat_out[w, pid], xquat)
            for j in range(jntadr, jntadr + jntnum):
                qadr = jnt_qposadr[j]
                axis = jnt_axis[arow, j]
                xanchor = _rot_vec_quat(jnt_pos[jrow, j], xquat) + xpos
                xaxis = _rot_vec_quat(axis, xquat)
                if jnt_type[j] == SLIDE:
                    xpos += xaxis * (qpos_in[w, qadr] - qpos0[w % qpos0.shape[0], qadr])
                elif jnt_type[j] == HINGE:
                    qloc = _axis_angle_to_quat(axis, qpos_in[w, qadr] - qpos0[w % qpos0.shape[0], qadr])
                    xquat = quat_mul(xquat, qloc)
                    xpos = xanchor - _rot_vec_quat(jnt_pos[jrow, j], xquat)  # rotate about the anchor
                xanchor_out[w, j] = xanchor
                xaxis_out[w, j] = xaxis
            xquat = wp.normalize(xquat)
        xpos_out[w, b] = xpos
        xquat_out[w, b] = xquat
        xipos = xpos + _rot_vec_quat(body_ipos[w % body_ipos.shape[0], b], xquat)
        xipos_out[w, b] = xipos
        subtree_com_out[w, b] = xipos * body_mass[mrow, b]

    # 2) subtree CoMs, children first: every child (id > b) has been added to b when b is reached.
    srow = w % body_subtreemass.shape[0]
    for k in range(nbody):
        b = nbody - 1 - k
        acc = subtree_com_out[w, b]
        if b > 0:
            pid = body_parentid[b]
            subtree_com_out[w, pid] = subtree_com_out[w, pid] + acc
        mass = body_subtreemass[srow, b]
        if mass != 0.0:
            subtree_com_out[w, b] = acc / mass

    # 3) spatial velocities, parents first (mujoco-warp _cdof + _comvel_branch).
    cvel_out[w, 0] = wp.spatial_vector(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    for b in range(1, nbody):
        cvel = cvel_out[w, body_parentid[b]]
        root_com = subtree_com_out[w, body_rootid[b]]
        dofid = body_dofadr[b]
        jntadr = body_jntadr[b]
        for j in range(jntadr, jntadr + body_jntnum[b]):
            offset = root_com - xanchor_out[w, j]
            if jnt_type[j] == FREE:
                cvel += wp.spatial_vector(0.0, 0.0, 0.0, 1.0, 0.0, 0.0) * qvel_in[w, dofid + 0]
                cvel += wp.spatial_vector(0.0, 0.0, 0.0, 0.0, 1.0, 0.0) * qvel_in[w, dofid + 1]
                cvel += wp.spatial_vector(0.0, 0.0, 0.0, 0.0, 0.0, 1.0) * qvel_in[w, dofid + 2]
                rot = wp.transpose(_quat_to_mat(xquat_out[w, b]))  # rows: the body axes in world axes
                for k in range(3):
                    r = rot[k]
                    cvel += wp.spatial_vector(r, wp.cross(r, offset)) * qvel_in[w, dofid + 3 + k]
                dofid += 6
            else:
                a = xaxis_out[w, j]
                cdof = wp.spatial_vector(wp.vec3(0.0), a)  # slide
                if jnt_type[j] == HINGE:
                    cdof = wp.spatial_vector(a, wp.cross(a, offset))
                cvel += cdof * qvel_in[w, dofid]
                dofid += 1
        cvel_out[w, b] = cvel


def check_supported(mjm: mujoco.MjModel) -> None:
    """Refuse a model this kernel does not cover: ball joints or mocap bodies."""
    bad = sorted({int(t) for t in np.asarray(mjm.jnt_type)} - set(SUPPORTED_JOINTS))
    if bad:
        raise ValueError(f"body_kinematics: joint types {bad} unsupported (free, slide and hinge only)")
    if mjm.nmocap:
        raise ValueError("body_kinematics: mocap bodies unsupported")


def body_kinematics(m, d, mask: wp.array | None = None) -> None:
    """Poses, body/subtree CoMs and ``cvel`` of every world from ``d.qpos``/``d.qvel`` (one launch).

    Args:
        m: ``mujoco_warp.Model`` (free/slide/hinge joints, no mocap: ``check_supported``).
        d: ``mujoco_warp.Data``; writes ``xpos``, ``xquat``, ``xipos``, ``xanchor``, ``xaxis``,
            ``subtree_com``, ``cvel`` (module docstring), as ``mjw.kinematics`` + ``com_pos`` + ``com_vel``.
        mask: (nworld,) bool, or None (every world): only these worlds' rows are written, the
            others stay bit-identical. The launch covers every world either way (early exit), so
            its arguments are the same at every call: fine inside a captured graph.
    """
    wp.launch(
        body_kinematics_kernel,
        dim=d.nworld,
        inputs=[
            m.qpos0, m.body_parentid, m.body_rootid, m.body_jntnum, m.body_jntadr, m.body_dofadr, m.body_pos,
            m.body_quat, m.body_ipos, m.body_mass, m.body_subtreemass, m.jnt_type, m.jnt_qposadr, m.jnt_pos,
            m.jnt_axis, d.qpos, d.qvel, mask, int(mask is not None),
        ],
        outputs=[d.xpos, d.xquat, d.xipos, d.xanchor, d.xaxis, d.subtree_com, d.cvel],
        device=d.qpos.device,
    )  # fmt: skip
