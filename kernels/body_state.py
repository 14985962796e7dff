"""World-frame body velocities at the body frame origin, from mujoco-warp's ``cvel``.

Equals ``mujoco.mj_objectVelocity(m, d, mjOBJ_XBODY, b, res, 0)`` (mjOBJ_BODY would report the CoM).

``cvel[w, b]`` is the spatial velocity ``[ω, v]`` of body b with the linear part taken at the
subtree CoM of its tree root (``subtree_com[w, body_rootid[b]]``), in world axes. The velocity of
the body frame origin ``xpos`` is ``v + ω × (xpos − subtree_com[root])`` (docs/CONTRACTS.md).
"""

from __future__ import annotations

import warp as wp


@wp.func
def origin_velocity(cvel: wp.spatial_vector, xpos: wp.vec3, root_com: wp.vec3) -> wp.vec3:
    """Linear velocity (m/s, world) of the point ``xpos`` of a body with spatial velocity ``cvel``."""
    ang = wp.vec3(cvel[0], cvel[1], cvel[2])
    lin = wp.vec3(cvel[3], cvel[4], cvel[5])
    return lin + wp.cross(ang, xpos - root_com)


@wp.kernel
def body_velocity_kernel(
    xpos: wp.array2d(dtype=wp.vec3),
    subtree_com: wp.array2d(dtype=wp.vec3),
    cvel: wp.array2d(dtype=wp.spatial_vector),
    body_rootid: wp.array(dtype=int),
    use_rootid: int,
    # out
    lin_vel: wp.array2d(dtype=wp.vec3),
    ang_vel: wp.array2d(dtype=wp.vec3),
):
    """Per (world, body): body-origin linear (m/s) and angular (rad/s) velocity, world frame."""
    w, b = wp.tid()
    root = wp.min(b, 1)  # single free-floating tree: every robot body's root is body 1
    if use_rootid != 0:
        root = body_rootid[b]
    v = cvel[w, b]
    lin_vel[w, b] = origin_velocity(v, xpos[w, b], subtree_com[w, root])
    ang_vel[w, b] = wp.vec3(v[0], v[1], v[2])


def compute_body_velocities(
    xpos: wp.array,
    subtree_com: wp.array,
    cvel: wp.array,
    lin_vel: wp.array,
    ang_vel: wp.array,
    body_rootid: wp.array | None = None,
) -> None:
    """Body-origin linear and angular velocity of every body of every world (world frame).

    Args:
        xpos: (nworld, nbody) vec3, body frame origins (``data.xpos``).
        subtree_com: (nworld, nbody) vec3 (``data.subtree_com``).
        cvel: (nworld, nbody) spatial_vector ``[ang, lin]`` (``data.cvel``).
        lin_vel: (nworld, nbody) vec3 output, m/s; column 0 is the world body.
        ang_vel: (nworld, nbody) vec3 output, rad/s.
        body_rootid: (nbody,) int32 (``model.body_rootid``); None assumes one tree rooted at body 1
            (the G1 scene: bodies 1..30 hang off the pelvis free joint).
    """
    wp.launch(
        body_velocity_kernel,
        dim=cvel.shape,
        inputs=[xpos, subtree_com, cvel, body_rootid, int(body_rootid is not None)],
        outputs=[lin_vel, ang_vel],
        device=cvel.device,
    )
