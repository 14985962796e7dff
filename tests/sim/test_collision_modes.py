"""Collision modes of the scene (full / floor / corpus), the corpus pair list and its extractor."""

import mujoco
import numpy as np
import pytest

from fast_warp import robot
from fast_warp.config_cli import ConfigError, from_dict, to_dict
from fast_warp.env.config import EnvConfig
from fast_warp.sim.contact_pairs import (
    PairList,
    candidate_pairs,
    close_pairs,
    kept_body_pairs,
    load_pairs,
    margin_model,
    motion_qpos,
    save_pairs,
)
from fast_warp.sim.scene import COLLISION_MODES, CONTACT_PAIRS_YAML, FLOOR_NAME, SceneConfig, build_model


@pytest.fixture(scope="module")
def models() -> dict[str, mujoco.MjModel]:
    return {mode: build_model(SceneConfig(collisions=mode)) for mode in COLLISION_MODES}


def _lifted() -> np.ndarray:
    """The default pose, 20 cm above the floor."""
    q = np.zeros(7 + robot.NUM_JOINTS)
    q[2], q[3] = robot.DEFAULT_ROOT_HEIGHT + 0.2, 1.0  # feet off the floor: only self-contacts
    q[7:] = robot.DEFAULT_JOINT_POS
    return q


def _folded_arm() -> np.ndarray:
    """The left arm folded across the chest (shoulder pitched forward, rolled in, elbow bent): the
    elbow capsule sinks into the torso (a pair the training corpus lists)."""
    q = _lifted()
    j = {n: 7 + i for i, n in enumerate(robot.JOINT_NAMES)}
    q[j["left_shoulder_pitch_joint"]] = -1.2
    q[j["left_shoulder_roll_joint"]] = -0.6
    q[j["left_elbow_joint"]] = 1.6
    return q


def _contacts(model: mujoco.MjModel, qpos: np.ndarray) -> set[tuple[str, str]]:
    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    mujoco.mj_kinematics(model, data)
    mujoco.mj_collision(model, data)
    return {tuple(sorted(model.geom(g).name for g in c.geom)) for c in data.contact[: data.ncon]}


def _touch(model: mujoco.MjModel, g1: str, g2: str, extra_floor: bool = False) -> set[tuple[str, str]]:
    """Contacts found when geom g2 is moved onto geom g1 (kinematics run, then g2's world position is
    set to g1's: mj_collision reads geom_xpos/xmat), robot lifted off the floor unless ``extra_floor``."""
    data = mujoco.MjData(model)
    data.qpos[:] = _lifted()
    if extra_floor:
        data.qpos[2] = 0.3  # pelvis low: legs through the floor
    mujoco.mj_kinematics(model, data)
    a, b = model.geom(g1).id, model.geom(g2).id
    data.geom_xpos[b] = data.geom_xpos[a] + 0.01
    mujoco.mj_collision(model, data)
    return {tuple(sorted(model.geom(g).name for g in c.geom)) for c in data.contact[: data.ncon]}


# A pair the corpus lists (hand against thigh) and one it does not (left wrist against the right
# shoulder: no training clip brings them within 2 cm, G1 Moves M does; checked below against the file).
# Both bodies of each have one collision geom: MuJoCo's midphase keeps static body-frame boxes for
# bodies with several, which moving geom_xpos (``_touch``) would not update.
LISTED = ("left_hand_collision", "left_thigh_collision")
UNLISTED = ("left_wrist_collision", "right_shoulder_yaw_collision")


def test_every_mode_builds_the_same_robot(models):
    full = models["full"]
    for mode, m in models.items():
        assert (m.ngeom, m.nbody, m.nu, m.npair) == (full.ngeom, full.nbody, full.nu, 0), mode
        np.testing.assert_array_equal(m.geom_condim, full.geom_condim)
        np.testing.assert_array_equal(m.geom_friction, full.geom_friction)
        np.testing.assert_array_equal(m.geom_priority, full.geom_priority)


def test_interpenetrating_limbs_collide_except_in_floor_mode(models):
    pose = _folded_arm()
    assert not _contacts(models["full"], _lifted())  # the default pose touches nothing
    for mode in COLLISION_MODES:
        got = _contacts(models[mode], pose)
        want = {
            ("left_elbow_yaw_collision", "torso_collision"),
            ("left_shoulder_yaw_collision", "torso_collision"),
        }
        assert got == (set() if mode == "floor" else want), mode


def test_floor_mode_has_no_self_collisions(models):
    for mode in COLLISION_MODES:
        got = _touch(models[mode], *LISTED)
        assert (tuple(sorted(LISTED)) in got) == (mode != "floor"), (mode, got)
        assert all(FLOOR_NAME not in pair for pair in got)  # lifted off the floor
    unlisted = tuple(sorted(UNLISTED))
    assert unlisted in _touch(models["full"], *UNLISTED)
    assert unlisted not in _touch(models["corpus"], *UNLISTED)  # excluded body pair
    assert unlisted not in _touch(models["floor"], *UNLISTED)


def test_every_mode_keeps_floor_contacts(models):
    for mode in COLLISION_MODES:
        got = _touch(models[mode], *LISTED, extra_floor=True)
        assert any(FLOOR_NAME in pair for pair in got), mode


def test_candidate_pairs_per_mode(models):
    counts = {mode: candidate_pairs(m) for mode, m in models.items()}
    print(counts)  # -s shows the numbers (also printed by python -m fast_warp.sim.contact_pairs)
    floors = {c["floor"] for c in counts.values()}
    assert len(floors) == 1 and floors.pop() == 33  # the 33 robot collision geoms vs the plane
    assert counts["floor"]["self"] == 0
    assert 0 < counts["corpus"]["self"] < counts["full"]["self"]
    assert counts["full"]["nexclude"] == counts["floor"]["nexclude"] == 4  # the MJCF's own excludes


def test_pair_file_names_only_existing_geoms(models):
    pairs = load_pairs(CONTACT_PAIRS_YAML)
    names = {models["full"].geom(i).name for i in range(models["full"].ngeom)}
    assert pairs.frames > 100_000 and pairs.margin == 0.02 and pairs.motions == "corpus:g1moves_train"
    assert pairs.geom_pairs and all(a in names and b in names for a, b in pairs.geom_pairs)
    assert all(a < b and n >= 1 for (a, b), n in pairs.geom_pairs.items())
    assert tuple(sorted(LISTED)) in pairs.geom_pairs and tuple(sorted(UNLISTED)) not in pairs.geom_pairs
    body = kept_body_pairs(models["full"], [tuple(sorted(UNLISTED))])
    assert not body & kept_body_pairs(models["full"], pairs.geom_pairs)  # excluded in corpus mode


def test_pair_file_with_an_unknown_geom_is_refused(tmp_path):
    path = save_pairs(
        PairList({("left_hand_collision", "tail_collision"): 3}, frames=10), tmp_path / "p.yaml"
    )
    with pytest.raises(ValueError, match="tail_collision"):
        build_model(SceneConfig(collisions="corpus", contact_pairs=path))


def test_pair_list_round_trip(tmp_path):
    pairs = PairList({("a", "b"): 5, ("c", "d"): 1}, frames=9, margin=0.01, motions="x", stride=2, clips=1)
    assert load_pairs(save_pairs(pairs, tmp_path / "p.yaml", "cmd")) == pairs


def test_extractor_finds_a_known_pair():
    """The default pose (arms clear of the body), then twice the folded-arm pose: the elbow-torso pair
    is counted in 2 of 3 frames."""
    model = margin_model(0.02)
    q0, q1 = _lifted(), _folded_arm()
    before, _ = close_pairs(model, [q0])
    counts, frames = close_pairs(model, [q0, q1, q1])
    assert frames == 3
    new = {p: n for p, n in counts.items() if p not in before}
    assert new and all(n == 2 for n in new.values()), counts
    assert ("left_elbow_yaw_collision", "torso_collision") in new, new


def test_motion_qpos_layout():
    class M:
        body_pos_w = np.arange(4 * 30 * 3, dtype=float).reshape(4, 30, 3)
        body_quat_w = np.tile([1.0, 0, 0, 0], (4, 30, 1))
        joint_pos = np.ones((4, 29))

    q = motion_qpos(M, stride=2)
    assert q.shape == (2, 36)
    np.testing.assert_array_equal(q[1, :3], M.body_pos_w[2, 0])
    np.testing.assert_array_equal(q[:, 3:7], [[1, 0, 0, 0]] * 2)


def test_old_self_collisions_configs_upgrade():
    stored = to_dict(EnvConfig())
    scene = stored["sim"]["scene"]
    del scene["collisions"], scene["contact_pairs"]
    for old, new in ((True, "full"), (False, "floor"), ("false", "floor")):
        scene["self_collisions"] = old
        assert from_dict(EnvConfig, stored, strict=False).sim.scene.collisions == new
        assert from_dict(EnvConfig, stored).sim.scene.collisions == new  # strict readers too
    scene["collisions"] = "full"  # the new key beside a contradicting old one
    with pytest.raises(ConfigError, match="contradicts"):
        from_dict(EnvConfig, stored)
    scene["self_collisions"] = True
    assert from_dict(EnvConfig, stored).sim.scene.collisions == "full"


def test_unknown_mode_is_refused():
    with pytest.raises(ValueError, match="collisions"):
        SceneConfig(collisions="some")


@pytest.mark.parametrize("mode", ["floor", "corpus"])
def test_newton_backend_refuses_other_modes(mode):
    newton_sim = pytest.importorskip("fast_warp.sim.newton_sim")
    from fast_warp.sim.config import SimConfig

    with pytest.raises(ValueError, match="runs only 'full'"):
        newton_sim.NewtonSim(SimConfig(num_worlds=1, device="cpu", scene=SceneConfig(collisions=mode)))
