"""BatchedSim on Warp's CPU device: physics agrees with CPU MuJoCo, views alias, resets are local."""

import mujoco
import numpy as np
import pytest
import torch
import warp as wp

from fast_warp import robot
from fast_warp.sim import BatchedSim, SimConfig

NUM_WORLDS = 4


@pytest.fixture(scope="module")
def sim() -> BatchedSim:
    return BatchedSim(SimConfig(num_worlds=NUM_WORLDS, device="cpu"))


def test_views_alias_warp_memory(sim):
    assert sim.qpos.data_ptr() == sim.data.qpos.ptr
    assert sim.ctrl.data_ptr() == sim.data.ctrl.ptr
    assert sim.xpos.data_ptr() == sim.data.xpos.ptr
    sim.ctrl[1, 3] = 0.123
    assert sim.data.ctrl.numpy()[1, 3] == pytest.approx(0.123)
    sim.reset_to_default()


def test_matches_cpu_mujoco(sim):
    """Same initial state and PD targets: MuJoCo-Warp (float32) tracks CPU MuJoCo (float64)."""
    rng = np.random.default_rng()
    sim.reset_to_default()
    target = robot.DEFAULT_JOINT_POS + 0.1 * rng.standard_normal(29)
    sim.ctrl[:] = torch.as_tensor(target, dtype=sim.ctrl.dtype)
    m = sim.mjm
    d = mujoco.MjData(m)
    d.qpos[:] = sim.default_qpos()
    d.ctrl[:] = target
    for _ in range(10):  # 10 policy steps = 0.2 s: landing and first contacts included
        sim.step()
        for _ in range(sim.cfg.substeps):
            mujoco.mj_step(m, d)
    q = sim.qpos.numpy()
    np.testing.assert_allclose(q[0, :3], d.qpos[:3], atol=5e-3)
    np.testing.assert_allclose(q[0, 7:], d.qpos[7:], atol=2e-2)
    np.testing.assert_allclose(q, np.repeat(q[:1], NUM_WORLDS, axis=0), atol=1e-6)  # worlds identical


def test_default_pose_under_pd_stays_up(sim):
    """Zero action: PD on the default pose keeps the G1 up for 1 s in every world.

    With BeyondMimic's soft gains the zero-action G1 is an inverted pendulum on the ankle
    springs (2·28.5 N·m/rad against m·g·h ≈ 200 N·m/rad): it tips over after ~1.2 s in plain
    MuJoCo too. Standing longer is the policy's job (see tests/env).
    """
    sim.reset_to_default()
    for _ in range(50):
        sim.step()
    assert (sim.qpos[:, 2] > 0.65).all(), sim.qpos[:, 2]
    up = sim.xquat[:, 1, 0].abs()  # |w| of the pelvis quaternion
    assert (up > 0.97).all()
    assert bool(sim.finite_mask().all())


def test_reset_subset_leaves_others(sim):
    sim.reset_to_default()
    for _ in range(3):
        sim.step()
    before = sim.qpos.clone(), sim.qvel.clone()
    mask = torch.tensor([False, True, False, True])
    qpos = before[0].clone()
    qpos[:, 0] += 1.0  # move reset worlds 1 m along x
    qvel = torch.zeros_like(before[1])
    sim.reset_worlds(mask, qpos, qvel)
    after = sim.qpos, sim.qvel
    assert torch.equal(after[0][~mask], before[0][~mask])
    assert torch.equal(after[1][~mask], before[1][~mask])
    torch.testing.assert_close(after[0][mask], qpos[mask])
    assert torch.count_nonzero(after[1][mask]) == 0
    # forward kinematics ran for the reset worlds only in effect: pelvis xpos follows qpos
    torch.testing.assert_close(sim.xpos[mask, 1], sim.qpos[mask, :3])


def test_reset_rejects_bad_shapes(sim):
    with pytest.raises(ValueError, match="mask must have shape"):
        sim.reset_worlds(torch.ones(3, dtype=torch.bool), sim.qpos, sim.qvel)
    with pytest.raises(ValueError, match="qpos/qvel"):
        sim.reset_worlds(torch.ones(NUM_WORLDS, dtype=torch.bool), sim.qpos[:, :10], sim.qvel)


def test_rejects_zero_worlds():
    with pytest.raises(ValueError, match="num_worlds"):
        BatchedSim(SimConfig(num_worlds=0, device="cpu"))


def test_device_choice():
    assert wp.get_device("cpu").is_cpu


def test_out_of_memory_names_the_world_count(monkeypatch):
    """An allocation failure inside mujoco-warp becomes an error that says what to change."""
    import mujoco_warp as mjw

    def fail(*args, **kwargs):
        raise RuntimeError("Failed to allocate 123456789 bytes on device 'cpu'")

    monkeypatch.setattr(mjw, "make_data", fail)
    with pytest.raises(MemoryError, match="7 worlds .* lower --env.num_worlds"):
        BatchedSim(SimConfig(num_worlds=7, device="cpu"))


def test_deterministic_mode_reaches_the_solver_and_keeps_the_physics(sim):
    """sim.deterministic switches on every MuJoCo-Warp determinism feature (contact sort, constraint row
    order, order-invariant atomics). The CPU step is deterministic already, so it changes no bit here;
    what it buys is repeatability on a GPU."""
    import mujoco_warp as mjw

    det = BatchedSim(SimConfig(num_worlds=NUM_WORLDS, device="cpu", deterministic=True))
    assert det.model.opt.deterministic == int(mjw.DeterminismType.ALL) and sim.model.opt.deterministic == 0
    states = []
    for s in (sim, det):
        s.reset_to_default()
        for k in range(40):  # swinging joints, feet on the floor: contacts every step
            s.ctrl[:] = 0.3 * torch.sin(torch.arange(29.0) + 0.1 * k)
            s.step()
        assert int(s.nacon.sum()) > 0
        states.append(s.qpos.clone())
    assert torch.equal(states[0], states[1])
    sim.reset_to_default()
