"""The fused kinematics kernel vs float64 CPU MuJoCo and vs mujoco-warp's kinematics + com_pos + com_vel."""

from __future__ import annotations

import mujoco
import mujoco_warp as mjw
import numpy as np
import pytest
import torch
import warp as wp

from fast_warp.kernels.kinematics import body_kinematics, check_supported
from fast_warp.sim.batched import BatchedSim, SimConfig

FIELDS = ("xpos", "xquat", "xipos", "xanchor", "xaxis", "subtree_com", "cvel")
NW = 5


@pytest.fixture(scope="module")
def sim():
    return BatchedSim(SimConfig(num_worlds=NW, device="cpu"))


def _randomise(sim: BatchedSim, rng: np.random.Generator) -> np.ndarray:
    """Random state far from the default pose (unnormalised root quaternion, fast joints) and per-world
    body CoM offsets on every body; returns the per-world body_ipos (NW, nbody, 3)."""
    sim.reset_to_default()
    q = rng.normal(size=(NW, 4)) * rng.uniform(0.5, 2.0, size=(NW, 1))  # the kernel normalises
    sim.qpos[:, :3] = torch.as_tensor(rng.normal(size=(NW, 3)), dtype=torch.float32)
    sim.qpos[:, 3:7] = torch.as_tensor(q, dtype=torch.float32)
    sim.qpos[:, 7:] = torch.as_tensor(rng.uniform(-1.5, 1.5, size=(NW, 29)), dtype=torch.float32)
    sim.qvel[:] = torch.as_tensor(2.0 * rng.normal(size=(NW, sim.mjm.nv)), dtype=torch.float32)
    ipos = sim.mjm.body_ipos[None] + rng.uniform(-0.03, 0.03, size=(NW, sim.mjm.nbody, 3))
    sim.body_ipos[:] = torch.as_tensor(ipos, dtype=torch.float32)
    return sim.body_ipos.double().numpy()


def _outputs(sim: BatchedSim) -> dict[str, np.ndarray]:
    return {f: getattr(sim.data, f).numpy().astype(np.float64) for f in FIELDS}


def _clear(sim: BatchedSim) -> None:
    """Poison what the kernel must write (NaN), keeping the static world-body frame."""
    d = sim.data
    for f in FIELDS:
        t = wp.to_torch(getattr(d, f))
        t[:, 0 if f in ("xanchor", "xaxis", "subtree_com") else 1 :] = float("nan")  # joints: every row


def test_matches_float64_mujoco(sim, rng):
    ipos = _randomise(sim, rng)
    _clear(sim)
    with wp.ScopedDevice("cpu"):
        body_kinematics(sim.model, sim.data)
    got = _outputs(sim)
    for w in range(NW):
        mjd = _mujoco_f64(sim, ipos, w)
        for f, atol in (("xpos", 5e-6), ("xipos", 5e-6), ("xanchor", 5e-6), ("subtree_com", 5e-6)):
            np.testing.assert_allclose(got[f][w], getattr(mjd, f), atol=atol, err_msg=f"{f} world {w}")
        for f in ("xquat", "xaxis"):
            np.testing.assert_allclose(got[f][w], getattr(mjd, f), atol=2e-6, err_msg=f"{f} world {w}")
        np.testing.assert_allclose(got["cvel"][w], mjd.cvel, atol=3e-5, rtol=1e-6, err_msg=f"cvel {w}")
    assert np.abs(got["cvel"]).max() > 1.0  # a real velocity state, not zeros


def test_matches_mujoco_warp(sim, rng):
    """Every field as mujoco-warp's three calls write it (float32: same arithmetic, other sum order)."""
    _randomise(sim, rng)
    with wp.ScopedDevice("cpu"):
        mjw.kinematics(sim.model, sim.data)
        mjw.com_pos(sim.model, sim.data)
        mjw.com_vel(sim.model, sim.data)
        want = _outputs(sim)
        _clear(sim)
        body_kinematics(sim.model, sim.data)
    got = _outputs(sim)
    for f in FIELDS:
        # cvel sums spatial velocities down chains of up to ~10 bodies in another order than mujoco-warp:
        # |cvel| reaches ~10 here, so 10 float32 rounding steps give ~1e-5 (5e-6 was the worst of 41 random
        # states; the other fields matched exactly)
        atol = 2e-5 if f == "cvel" else 2e-6
        np.testing.assert_allclose(got[f], want[f], atol=atol, rtol=1e-6, err_msg=f)


def test_leaves_other_worlds_alone(sim, rng):
    """Only Data's own rows change: the kernel reads no neighbouring world (row w of every output)."""
    _randomise(sim, rng)
    with wp.ScopedDevice("cpu"):
        body_kinematics(sim.model, sim.data)
        once = _outputs(sim)
        sim.qpos[1:] += 0.1  # other worlds' state changes: world 0's outputs must not
        sim.qvel[1:] += 0.1
        body_kinematics(sim.model, sim.data)
    again = _outputs(sim)
    for f in FIELDS:
        np.testing.assert_array_equal(again[f][0], once[f][0], err_msg=f)
        assert not np.array_equal(again[f][1:], once[f][1:]), f


def _mujoco_f64(sim: BatchedSim, ipos: np.ndarray, w: int) -> mujoco.MjData:
    """Float64 CPU MuJoCo kinematics of world w's qpos/qvel with its body CoM offsets."""
    mjm, mjd = sim.mjm, mujoco.MjData(sim.mjm)
    nominal = mjm.body_ipos.copy()
    try:
        mjm.body_ipos[:] = ipos[w]
        mjd.qpos[:] = sim.qpos[w].double().numpy()
        mjd.qvel[:] = sim.qvel[w].double().numpy()
        mujoco.mj_kinematics(mjm, mjd)
        mujoco.mj_comPos(mjm, mjd)
        mujoco.mj_comVel(mjm, mjd)
    finally:
        mjm.body_ipos[:] = nominal
    return mjd


def test_mask_refreshes_only_masked_worlds(sim, rng):
    """With a mask (the env's reset worlds) the other worlds' rows stay bit-identical, even though their
    qpos/qvel changed; the masked worlds match float64 MuJoCo of their new state."""
    ipos = _randomise(sim, rng)
    with wp.ScopedDevice("cpu"):
        body_kinematics(sim.model, sim.data)
        before = _outputs(sim)
        # a new state for every world (not _randomise: its reset_to_default runs mjw.forward)
        sim.qpos[:, 7:] += torch.as_tensor(rng.uniform(-0.3, 0.3, size=(NW, 29)), dtype=torch.float32)
        sim.qpos[:, :3] += 0.1
        sim.qvel[:] += torch.as_tensor(rng.normal(size=(NW, sim.mjm.nv)), dtype=torch.float32)
        mask_np = np.array([True, False, True, False, False])
        body_kinematics(sim.model, sim.data, wp.array(mask_np, dtype=wp.bool))
    got = _outputs(sim)
    for f in FIELDS:
        np.testing.assert_array_equal(got[f][~mask_np], before[f][~mask_np], err_msg=f)
        assert not np.array_equal(got[f][mask_np], before[f][mask_np]), f
    for w in np.flatnonzero(mask_np):
        mjd = _mujoco_f64(sim, ipos, w)
        for f in ("xpos", "xipos", "xanchor", "subtree_com", "xquat", "xaxis"):
            # xipos[0]: the world body's static frame, not written (an earlier test's mjw.kinematics
            # placed it at the randomised world-body ipos, MuJoCo keeps 0)
            a, b = (got[f][w], getattr(mjd, f)) if f != "xipos" else (got[f][w][1:], mjd.xipos[1:])
            np.testing.assert_allclose(a, b, atol=5e-6, err_msg=f"{f} world {w}")
        np.testing.assert_allclose(got["cvel"][w], mjd.cvel, atol=3e-5, rtol=1e-6, err_msg=f"cvel {w}")
    with wp.ScopedDevice("cpu"):  # an all-true mask is the unmasked launch, bit for bit
        body_kinematics(sim.model, sim.data, wp.array(np.ones(NW, bool), dtype=wp.bool))
        masked = _outputs(sim)
        _clear(sim)
        body_kinematics(sim.model, sim.data)
    full = _outputs(sim)
    for f in FIELDS:
        np.testing.assert_array_equal(masked[f], full[f], err_msg=f)


def test_refuses_ball_joints_and_mocap():
    ball = mujoco.MjModel.from_xml_string(
        "<mujoco><worldbody><body><joint type='ball'/><geom size='.1'/></body></worldbody></mujoco>"
    )
    with pytest.raises(ValueError, match="joint types"):
        check_supported(ball)
    mocap = mujoco.MjModel.from_xml_string(
        "<mujoco><worldbody><body mocap='true'><geom size='.1'/></body></worldbody></mujoco>"
    )
    with pytest.raises(ValueError, match="mocap"):
        check_supported(mocap)
