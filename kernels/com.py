"""Whole-body centre of mass of the robot, per world.

CoM = Σ_b m_b · xipos_b / Σ_b m_b over the robot bodies (MuJoCo body ids 1..nbody−1; the world
body 0 is excluded). World frame, metres. ``body_mass`` may carry a per-world batch dimension:
mujoco-warp batched model arrays are (1, nbody) or (nworld, nbody), read at ``worldid % rows``.
"""

from __future__ import annotations

import warp as wp


@wp.func
def whole_body_com(
    body_mass: wp.array2d(dtype=float), xipos: wp.array2d(dtype=wp.vec3), worldid: int
) -> wp.vec3:
    """Mass-weighted mean of the body CoMs (world frame, m) of world ``worldid``; bodies 1..nbody−1."""
    mrow = worldid % body_mass.shape[0]
    acc = wp.vec3(0.0)
    mtot = wp.float32(0.0)
    for b in range(1, xipos.shape[1]):
        m = body_mass[mrow, b]
        acc += m * xipos[worldid, b]
        mtot += m
    return acc / wp.max(mtot, 1.0e-9)


@wp.kernel
def com_kernel(
    body_mass: wp.array2d(dtype=float),
    xipos: wp.array2d(dtype=wp.vec3),
    # out
    com: wp.array(dtype=wp.vec3),
):
    """Per world: mass-weighted mean of the body CoMs ``xipos`` (m, world frame)."""
    w = wp.tid()
    com[w] = whole_body_com(body_mass, xipos, w)


def compute_com(body_mass: wp.array, xipos: wp.array, com: wp.array) -> None:
    """Write the robot CoM of every world into ``com``.

    Args:
        body_mass: (1 or nworld, nbody) float32, kg (``model.body_mass``).
        xipos: (nworld, nbody) vec3, body CoM positions in the world frame (``data.xipos``).
        com: (nworld,) vec3 output, world frame, m.
    """
    wp.launch(com_kernel, dim=xipos.shape[0], inputs=[body_mass, xipos], outputs=[com], device=xipos.device)
