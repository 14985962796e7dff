"""Contact kernels vs CPU MuJoCo (mj_contactForce on the same states) and a NumPy reference."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import warp as wp

from fast_warp import robot
from fast_warp.kernels.body_state import compute_body_velocities
from fast_warp.kernels.com import compute_com
from fast_warp.kernels.contacts import ContactSensor, contact_tables

DEV = "cpu"


# ------------------------------------------------------------------------------------ real states
@pytest.fixture(scope="module")
def contact_states(sim4):
    """Four worlds after 0.5 s of standing: 0 standing (root sliding at 0.3 m/s), 1 left foot lifted,
    2 in the air, 3 sunk 0.35 m into the floor (shins, knees touch it)."""
    sim = sim4
    sim.reset_to_default()
    for _ in range(25):
        sim.step()
    q = sim.qpos.clone()
    q[1, 7 + robot.JOINT_NAMES.index("left_hip_pitch_joint")] -= 0.6
    q[1, 7 + robot.JOINT_NAMES.index("left_knee_joint")] += 0.9
    q[2, 2] += 0.5
    q[3, 2] -= 0.35
    sim.qpos[:] = q
    sim.qvel.zero_()
    sim.qvel[0, 0] = 0.3
    sim.forward()
    nw = sim.num_worlds
    com = wp.zeros(nw, dtype=wp.vec3, device=DEV)
    lin = wp.zeros((nw, 31), dtype=wp.vec3, device=DEV)
    ang = wp.zeros((nw, 31), dtype=wp.vec3, device=DEV)
    d = sim.data
    compute_com(sim.model.body_mass, d.xipos, com)
    compute_body_velocities(d.xpos, d.subtree_com, d.cvel, lin, ang, sim.model.body_rootid)
    sensor = ContactSensor(sim.mjm, nw, DEV)
    sensor.compute(d, com, lin)
    out = {k: getattr(sensor, k).numpy().copy() for k in _OUTPUTS}
    return sim, out, com.numpy(), _cpu_reference(sim)


_OUTPUTS = ("foot_force", "foot_contact", "foot_slip", "cop", "cop_valid", "body_force", "undesired_count")


def _cpu_reference(sim) -> dict[str, np.ndarray]:
    """Per-world foot forces, CoP, body forces and foot velocities from CPU MuJoCo in float64."""
    m = sim.mjm
    geom_foot, geom_body, floor = contact_tables(m)
    feet = [m.body(n).id for n in robot.FEET_BODIES]
    d = mujoco.MjData(m)
    f6 = np.zeros(6)
    res = np.zeros(6)
    out = {k: [] for k in ("foot_force", "cop_moment", "body_force", "foot_vel")}
    for w in range(sim.num_worlds):
        d.qpos[:] = sim.qpos[w].double().numpy()
        d.qvel[:] = sim.qvel[w].double().numpy()
        d.ctrl[:] = sim.ctrl[w].double().numpy()
        mujoco.mj_forward(m, d)
        ff, mom, bf = np.zeros(2), np.zeros(3), np.zeros(robot.NUM_BODIES)
        for i in range(d.ncon):
            con = d.contact[i]
            if con.efc_address < 0:
                continue
            mujoco.mj_contactForce(m, d, i, f6)
            g0, g1 = con.geom
            foot = geom_foot[g0] if g1 == floor else geom_foot[g1] if g0 == floor else -1
            if foot >= 0:
                ff[foot] += f6[0]
                mom += f6[0] * con.pos
            for b in {geom_body[g0], geom_body[g1]}:
                if b >= 0:
                    bf[b] += f6[0]
        vel = []
        for fid in feet:
            mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_XBODY, fid, res, 0)
            vel.append(res[3:].copy())
        out["foot_force"].append(ff)
        out["cop_moment"].append(mom)
        out["body_force"].append(bf)
        out["foot_vel"].append(vel)
    return {k: np.array(v) for k, v in out.items()}


def test_foot_forces_and_body_forces_match_cpu_mujoco(contact_states):
    _, out, _, ref = contact_states
    np.testing.assert_allclose(out["foot_force"], ref["foot_force"], rtol=0.03, atol=2.0)
    np.testing.assert_allclose(out["body_force"], ref["body_force"], rtol=0.03, atol=2.0)
    np.testing.assert_array_equal(out["foot_contact"], (ref["foot_force"] > 5.0).astype(np.float32))


def test_standing_cop_between_feet_under_com(contact_states):
    sim, out, com, ref = contact_states
    w = 0
    assert out["foot_contact"][w].tolist() == [1.0, 1.0] and out["cop_valid"][w] == 1.0
    cop = out["cop"][w]
    ref_cop = ref["cop_moment"][w] / ref["foot_force"][w].sum()
    np.testing.assert_allclose(cop[:2], ref_cop[:2], atol=5e-3)
    assert cop[2] == 0.0  # on the floor plane
    feet = sim.xpos[w, robot.body_indices(robot.FEET_BODIES) + 1].numpy()
    assert feet[1, 1] < cop[1] < feet[0, 1]  # between the right (−y) and left (+y) foot
    assert np.linalg.norm(cop[:2] - com[w, :2]) < 0.08  # CoM above the CoP when standing still
    assert out["undesired_count"][w] == 0.0


def test_single_foot_contact(contact_states):
    sim, out, _, ref = contact_states
    w = 1
    assert out["foot_contact"][w].tolist() == [0.0, 1.0]
    assert out["foot_force"][w, 0] == 0.0 and out["foot_force"][w, 1] > 50.0
    right = sim.xpos[w, robot.body_index("right_ankle_roll_link") + 1].numpy()
    assert np.linalg.norm(out["cop"][w, :2] - right[:2]) < 0.15  # under the supporting (right) foot
    np.testing.assert_allclose(
        out["cop"][w, :2], (ref["cop_moment"][w] / ref["foot_force"][w].sum())[:2], atol=5e-3
    )


def test_no_contact_cop_is_com_projection(contact_states):
    _, out, com, _ = contact_states
    w = 2
    assert out["foot_force"][w].tolist() == [0.0, 0.0] and out["cop_valid"][w] == 0.0
    np.testing.assert_allclose(out["cop"][w], [com[w, 0], com[w, 1], 0.0], atol=1e-6)
    assert out["foot_slip"][w].tolist() == [0.0, 0.0] and out["undesired_count"][w] == 0.0


def test_undesired_contacts_and_slip(contact_states):
    _, out, _, ref = contact_states
    ee = robot.body_indices(robot.END_EFFECTOR_BODIES)
    mask = np.ones(robot.NUM_BODIES, bool)
    mask[ee] = False
    expected = (ref["body_force"][:, mask] > 1.0).sum(1)
    np.testing.assert_array_equal(out["undesired_count"], expected)
    assert out["undesired_count"][3] >= 2  # both knees in the floor
    speed = np.linalg.norm(ref["foot_vel"][..., :2], axis=-1) * (ref["foot_force"] > 5.0)
    np.testing.assert_allclose(out["foot_slip"], speed, atol=1e-4)
    np.testing.assert_allclose(out["foot_slip"][0], [0.3, 0.3], atol=1e-4)  # whole robot sliding


# ------------------------------------------------------------------------------------ synthetic
def _np_contacts(tables, nacon, pos, geom, wid, adr, dim, efc, geom_xpos, com, vel, thr, uthr, self_only):
    geom_foot, geom_body, floor = tables
    nw = com.shape[0]
    ff, mom, bf = np.zeros((nw, 2)), np.zeros((nw, 3)), np.zeros((nw, robot.NUM_BODIES))
    for c in range(nacon):
        w = wid[c]
        if adr[c] < 0:
            continue
        rows = 1 if dim[c] == 1 else 2 * (dim[c] - 1)
        fn = efc[w, adr[c] : adr[c] + rows].sum()
        if fn <= 0:
            continue
        g0, g1 = geom[c]
        foot = geom_foot[g0] if g1 == floor else geom_foot[g1] if g0 == floor else -1
        if foot >= 0:
            ff[w, foot] += fn
            mom[w] += fn * pos[c]
        b0, b1 = geom_body[g0], geom_body[g1]
        if self_only and (b0 < 0 or b1 < 0):
            continue
        for b in {b0, b1}:
            if b >= 0:
                bf[w, b] += fn
    tot = ff.sum(1)
    cop = np.where(tot[:, None] > 1e-6, mom / np.maximum(tot, 1e-12)[:, None], com)
    cop[:, 2] = geom_xpos[:, floor, 2]
    on = (ff > thr).astype(float)
    fvel = vel[:, robot.body_indices(robot.FEET_BODIES) + 1]
    slip = on * np.linalg.norm(fvel[..., :2], axis=-1)
    mask = np.ones(robot.NUM_BODIES, bool)
    mask[robot.body_indices(robot.END_EFFECTOR_BODIES)] = False
    return dict(
        foot_force=ff, foot_contact=on, cop=cop, cop_valid=(tot > 1e-6).astype(float), body_force=bf,
        foot_slip=slip, undesired_count=(bf[:, mask] > uthr).sum(1),
    )  # fmt: skip


@pytest.mark.parametrize("self_only", [False, True])
def test_contact_arithmetic_matches_numpy(sim4, rng, self_only):
    mjm = sim4.mjm
    tables = contact_tables(mjm)
    geom_foot, geom_body, floor = tables
    nw, naconmax, njmax = 3, 64, 128
    nacon = 50
    foot_geoms = np.flatnonzero(geom_foot >= 0)
    robot_geoms = np.flatnonzero(geom_body >= 0)
    geom = np.zeros((naconmax, 2), np.int32)
    for c in range(naconmax):
        kind = rng.integers(3)
        if kind == 0:  # foot–floor, either order
            pair = [rng.choice(foot_geoms), floor]
        elif kind == 1:  # other robot geom–floor
            pair = [rng.choice(robot_geoms), floor]
        else:  # robot–robot
            pair = list(rng.choice(robot_geoms, 2, replace=False))
        geom[c] = pair if rng.random() < 0.5 else pair[::-1]
    wid = rng.integers(nw, size=naconmax).astype(np.int32)
    dim = rng.choice([1, 3], size=naconmax).astype(np.int32)
    adr = np.full((naconmax, 4), -1, np.int32)
    nxt = np.zeros(nw, int)
    for c in range(naconmax):
        w = wid[c]
        rows = 1 if dim[c] == 1 else 4
        if rng.random() < 0.9 and nxt[w] + rows <= njmax:
            adr[c, :rows] = nxt[w] + np.arange(rows)
            nxt[w] += rows
    efc = rng.uniform(0.0, 20.0, size=(nw, njmax))
    efc[:, ::7] = 0.0
    efc[:, nxt.max() :] = 1.0e6  # rows past the last address: must never be read
    pos = rng.normal(size=(naconmax, 3))
    geom_xpos = rng.normal(size=(nw, mjm.ngeom, 3))
    com = rng.normal(size=(nw, 3))
    vel = rng.normal(size=(nw, 31, 3))
    if nw > 2:  # world 2 has no foot–floor contact at all: CoP falls back to the CoM
        ff_mask = (wid[:nacon] == 2) & ((geom_foot[geom[:nacon, 0]] >= 0) | (geom_foot[geom[:nacon, 1]] >= 0))
        adr[:nacon][ff_mask] = -1

    sensor = ContactSensor(mjm, nw, DEV, force_threshold=10.0, undesired_threshold=15.0, self_only=self_only)
    wa = lambda x, t: wp.array(x, dtype=t, device=DEV)  # noqa: E731
    sensor.compute_from_arrays(
        wa(np.array([nacon], np.int32), int), wa(pos, wp.vec3), wa(geom, wp.vec2i), wa(wid, int),
        wa(adr, int), wa(dim, int), wa(efc, float), wa(geom_xpos, wp.vec3), wa(com, wp.vec3),
        wa(vel, wp.vec3),
    )  # fmt: skip
    ref = _np_contacts(
        tables, nacon, pos, geom, wid, adr[:, 0], dim, efc, geom_xpos, com, vel, 10.0, 15.0, self_only
    )
    for k, v in ref.items():
        np.testing.assert_allclose(getattr(sensor, k).numpy(), v, rtol=1e-5, atol=1e-4, err_msg=k)
    assert sensor.cop_valid.numpy()[2] == 0.0
