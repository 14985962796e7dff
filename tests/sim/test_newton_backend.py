"""Newton backend on Warp's CPU device: same scene as BatchedSim, same physics, same kernels' inputs."""

import numpy as np
import pytest
import torch
import warp as wp

from fast_warp import robot
from fast_warp.kernels.contacts import ContactSensor
from fast_warp.sim import BatchedSim, SimConfig
from fast_warp.sim.backend import SimBackend, make_sim
from fast_warp.sim.newton_sim import NewtonSim, bench_newton

NUM_WORLDS = 3
STEPS = 10  # policy steps = 0.2 s: landing and first foot contacts included
POS_TOL = 2e-3  # m (measured: ~1e-6, float32 round trips through Newton's coordinates)
QUAT_TOL = 2e-3
F32 = 1e-5  # Newton keeps model parameters in float32; MuJoCo compiles in float64


@pytest.fixture(scope="module")
def sims() -> tuple[BatchedSim, NewtonSim]:
    cfg = SimConfig(num_worlds=NUM_WORLDS, device="cpu")
    return make_sim(cfg, "mujoco_warp"), make_sim(cfg, "newton")


def _perturbed_state(sim, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Default pose with per-world joint, height and velocity noise (float64 → both backends)."""
    g = torch.Generator().manual_seed(seed)
    qpos = torch.as_tensor(sim.default_qpos(), dtype=torch.float32).repeat(NUM_WORLDS, 1)
    qpos[:, 7:] += 0.1 * torch.randn(NUM_WORLDS, 29, generator=g)
    qpos[:, 2] += 0.02 * torch.rand(NUM_WORLDS, generator=g)
    qvel = 0.2 * torch.randn(NUM_WORLDS, sim.qvel.shape[1], generator=g)
    return qpos, qvel


def _foot_contact(sim, sensor: ContactSensor) -> np.ndarray:
    com = wp.zeros(NUM_WORLDS, dtype=wp.vec3, device=sim.device)
    vel = wp.zeros((NUM_WORLDS, sim.mjm.nbody), dtype=wp.vec3, device=sim.device)
    sensor.compute(sim.data, com, vel)
    return sensor.foot_contact.numpy().astype(bool)


def test_both_satisfy_protocol(sims):
    for sim in sims:
        assert isinstance(sim, SimBackend)
    assert isinstance(sims[1], NewtonSim)
    assert not isinstance(object(), SimBackend)


def test_unknown_backend_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown sim backend 'physx'.*mujoco_warp, newton"):
        make_sim(SimConfig(num_worlds=1, device="cpu"), "physx")


def test_newton_compiles_our_scene(sims):
    ours, newton_sim = sims
    got, ref = newton_sim.solver.mj_model, ours.mjm
    assert newton_sim.mjm.nbody == ref.nbody and newton_sim.mjm.nu == ref.nu
    assert np.all(got.geom_gap == 0) and np.all(got.geom_margin == 0)  # Newton's 0.1 m gap turned off
    for f in ("timestep", "iterations", "ls_iterations", "integrator", "cone", "solver", "disableflags"):
        if f != "timestep":  # Newton passes the timestep per step (SceneConfig.timestep)
            assert getattr(got.opt, f) == getattr(ref.opt, f), f
    for f in (
        "actuator_gainprm",
        "actuator_biasprm",
        "actuator_forcerange",
        "dof_armature",
        "body_mass",
        "jnt_range",
    ):
        np.testing.assert_allclose(getattr(got, f), getattr(ref, f), rtol=F32, atol=1e-7, err_msg=f)
    # Collision filtering: the same geom pairs (by name) reach mujoco-warp's broadphase.
    names_n = [newton_sim.mjm.geom(i).name for i in range(newton_sim.mjm.ngeom)]
    names_b = [ref.geom(i).name for i in range(ref.ngeom)]
    pairs = lambda m, nm: {tuple(sorted((nm[a], nm[b]))) for a, b in m.nxn_geom_pair_filtered.numpy()}  # noqa: E731
    assert pairs(newton_sim.model, names_n) == pairs(ours.model, names_b)
    feet = [i for i, nm in enumerate(names_n) if "foot" in nm]
    np.testing.assert_allclose(got.geom_friction[feet, 0], 0.6, rtol=F32)
    for f in ("geom_friction", "geom_solref", "body_ipos", "body_mass", "body_invweight0", "dof_invweight0"):
        assert getattr(newton_sim.model, f).shape[0] == NUM_WORLDS, f  # per-world, as BatchedSim's


def test_views_alias_newton_internal_data(sims):
    sim = sims[1]
    assert sim.qpos.data_ptr() == sim.data.qpos.ptr
    assert sim.xquat.data_ptr() == sim.data.xquat.ptr
    assert sim.ctrl.data_ptr() == sim.data.ctrl.ptr == sim._control.mujoco.ctrl.ptr
    assert sim.geom_friction.data_ptr() == sim.model.geom_friction.ptr


def test_parity_with_batched_sim(sims):
    """Same initial states, per-world model edits and PD targets: poses, CoM and foot contacts agree."""
    ours, newton_sim = sims
    qpos, qvel = _perturbed_state(ours, seed=0)
    target = torch.as_tensor(robot.DEFAULT_JOINT_POS, dtype=torch.float32) + 0.1 * torch.randn(
        NUM_WORLDS, 29, generator=torch.Generator().manual_seed(1)
    )
    everyone = torch.ones(NUM_WORLDS, dtype=torch.bool)
    sensors = []
    for sim in sims:
        sim.reset_worlds(everyone, qpos, qvel)
        sim.geom_friction[1, :, 0] = 0.4  # per-world randomisation, as the env writes it
        sim.body_ipos[2, 16] += torch.tensor([0.02, 0.0, 0.01])  # torso CoM shift in world 2
        sim.set_const()
        sim.ctrl.copy_(target)
        sensors.append(ContactSensor(sim.mjm, NUM_WORLDS, sim.device))
    touched = np.zeros((NUM_WORLDS, 2), bool)
    for _ in range(STEPS):
        for sim in sims:
            sim.step()
        torch.testing.assert_close(newton_sim.xpos, ours.xpos, atol=POS_TOL, rtol=0)
        torch.testing.assert_close(newton_sim.xquat, ours.xquat, atol=QUAT_TOL, rtol=0)
        torch.testing.assert_close(newton_sim.subtree_com[:, 1], ours.subtree_com[:, 1], atol=POS_TOL, rtol=0)
        contact = _foot_contact(ours, sensors[0])
        np.testing.assert_array_equal(_foot_contact(newton_sim, sensors[1]), contact)
        touched |= contact
    assert touched.any(), "no foot ever touched the floor: the horizon tests nothing"
    assert (newton_sim.qpos[:, 7:] - qpos[:, 7:]).abs().max() > 0.01  # the robots moved
    for sim in sims:
        sim.geom_friction[1, :, 0] = sim.geom_friction[0, :, 0]
        sim.body_ipos[2] = sim.body_ipos[0]
        sim.set_const()


def test_newton_state_conventions(sims):
    """Newton's own State (xyzw, Newton body order) matches our wxyz MuJoCo-order views."""
    sim = sims[1]
    sim.reset_worlds(torch.ones(NUM_WORLDS, dtype=torch.bool), *_perturbed_state(sim, seed=2))
    body_q = sim.newton_body_q()
    torch.testing.assert_close(body_q[..., :3], sim.xpos[:, 1:], atol=1e-5, rtol=0)
    wxyz = body_q[..., [6, 3, 4, 5]]
    dot = (wxyz * sim.xquat[:, 1:]).sum(-1).abs()
    torch.testing.assert_close(dot, torch.ones_like(dot), atol=1e-5, rtol=0)


def test_reset_subset_leaves_others_on_newton(sims):
    """Resets written into data reach Newton's state; untouched worlds evolve as without the reset."""
    ours, newton_sim = sims
    qpos, qvel = _perturbed_state(ours, seed=3)
    everyone = torch.ones(NUM_WORLDS, dtype=torch.bool)
    mask = torch.tensor([False, True, False])
    for sim in sims:
        sim.reset_worlds(everyone, qpos, qvel)
        sim.ctrl[:] = torch.as_tensor(robot.DEFAULT_JOINT_POS, dtype=torch.float32)
        for _ in range(3):
            sim.step()
    before = newton_sim.qpos.clone(), newton_sim.qvel.clone()
    new_qpos = before[0].clone()
    new_qpos[:, 0] += 1.0  # reset worlds 1 m along x, at rest
    for sim in sims:
        sim.reset_worlds(mask, new_qpos, torch.zeros_like(before[1]))
    assert torch.equal(newton_sim.qpos[~mask], before[0][~mask])
    assert torch.equal(newton_sim.qvel[~mask], before[1][~mask])
    torch.testing.assert_close(newton_sim.xpos[1, 1, 0], new_qpos[1, 0])  # forward ran
    for _ in range(2):
        for sim in sims:
            sim.step()
        torch.testing.assert_close(newton_sim.qpos, ours.qpos, atol=POS_TOL, rtol=0)
    assert newton_sim.qpos[1, 0] > before[0][1, 0] + 0.9  # the reset world did not snap back
    assert bool(newton_sim.finite_mask().all())


def test_bench_newton_runs():
    row = bench_newton(worlds=2, steps=2, device="cpu")
    assert row["newton_env_sps"] > 0 and row["batched_env_sps"] > 0
    assert row["newton_finite"] and row["batched_finite"]
