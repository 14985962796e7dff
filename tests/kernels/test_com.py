"""Whole-body CoM and body-origin velocities vs NumPy (random) and MuJoCo (real G1 states)."""

from __future__ import annotations

import mujoco
import numpy as np
import torch
import warp as wp

from fast_warp.kernels.body_state import compute_body_velocities
from fast_warp.kernels.com import compute_com


def test_com_random_per_world_masses(rng):
    for rows in (1, 5):
        nworld, nbody = 5, 31
        mass = rng.uniform(0.1, 10.0, size=(rows, nbody))
        xipos = rng.normal(size=(nworld, nbody, 3))
        com = wp.zeros(nworld, dtype=wp.vec3, device="cpu")
        compute_com(
            wp.array(mass, dtype=float, device="cpu"), wp.array(xipos, dtype=wp.vec3, device="cpu"), com
        )
        m = np.broadcast_to(mass, (nworld, nbody))[:, 1:]
        ref = (m[..., None] * xipos[:, 1:]).sum(1) / m.sum(1, keepdims=True)
        np.testing.assert_allclose(com.numpy(), ref, atol=1e-5)


def test_com_equals_subtree_com_of_root(sim4, rng):
    sim = sim4
    sim.reset_to_default()
    sim.qpos[:, 7:] += torch.as_tensor(rng.uniform(-0.3, 0.3, size=(sim.num_worlds, 29)), dtype=torch.float32)
    sim.forward()
    com = wp.zeros(sim.num_worlds, dtype=wp.vec3, device="cpu")
    compute_com(sim.model.body_mass, sim.data.xipos, com)
    np.testing.assert_allclose(com.numpy(), sim.subtree_com[:, 1].numpy(), atol=1e-5)


def test_body_velocities_match_mj_object_velocity(sim4, rng):
    sim = sim4
    sim.reset_to_default()
    nw = sim.num_worlds
    sim.qpos[:, 7:] += torch.as_tensor(rng.uniform(-0.3, 0.3, size=(nw, 29)), dtype=torch.float32)
    q = rng.normal(size=(nw, 4))
    sim.qpos[:, 3:7] = torch.as_tensor(q / np.linalg.norm(q, axis=1, keepdims=True), dtype=torch.float32)
    sim.qvel[:] = torch.as_tensor(rng.normal(size=(nw, sim.mjm.nv)), dtype=torch.float32)
    sim.forward()
    lin = wp.zeros((nw, 31), dtype=wp.vec3, device="cpu")
    ang = wp.zeros((nw, 31), dtype=wp.vec3, device="cpu")
    d = sim.data
    compute_body_velocities(d.xpos, d.subtree_com, d.cvel, lin, ang, sim.model.body_rootid)
    results = [(lin.numpy(), ang.numpy())]
    compute_body_velocities(d.xpos, d.subtree_com, d.cvel, lin, ang)  # single-tree default
    results.append((lin.numpy(), ang.numpy()))
    mjd = mujoco.MjData(sim.mjm)
    res = np.zeros(6)
    for w in range(nw):
        mjd.qpos[:] = sim.qpos[w].double().numpy()
        mjd.qvel[:] = sim.qvel[w].double().numpy()
        mujoco.mj_forward(sim.mjm, mjd)
        for b in range(1, sim.mjm.nbody):
            # XBODY: at the frame origin (mjOBJ_BODY would give the CoM velocity)
            mujoco.mj_objectVelocity(sim.mjm, mjd, mujoco.mjtObj.mjOBJ_XBODY, b, res, 0)
            scale = 1.0 + np.abs(res).max()
            for lin, ang in results:
                np.testing.assert_allclose(ang[w, b], res[:3], atol=2e-4 * scale)
                np.testing.assert_allclose(lin[w, b], res[3:], atol=2e-4 * scale)
