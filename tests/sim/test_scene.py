"""The compiled G1 scene: joints, actuators, gains and options as fast_warp.robot says."""

from pathlib import Path

import mujoco
import numpy as np
import pytest

from fast_warp import robot
from fast_warp.sim.scene import FLOOR_NAME, SceneConfig, build_model


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return build_model()


def test_joint_and_actuator_order(model):
    assert model.nu == 29
    assert tuple(model.joint(i).name for i in range(1, model.njnt)) == robot.JOINT_NAMES
    for a in range(model.nu):
        assert model.joint(model.actuator_trnid[a, 0]).name == robot.JOINT_NAMES[a]


def test_gains_armature_limits(model):
    np.testing.assert_allclose(model.actuator_gainprm[:, 0], robot.STIFFNESS)
    np.testing.assert_allclose(model.actuator_biasprm[:, 1], -robot.STIFFNESS)
    np.testing.assert_allclose(model.actuator_biasprm[:, 2], -robot.DAMPING)
    np.testing.assert_allclose(model.actuator_forcerange[:, 1], robot.EFFORT_LIMIT)
    np.testing.assert_allclose(model.dof_armature[6:], robot.ARMATURE)
    # independent check of two motors' numbers: 7520-14 hip pitch and the parallel 5020 ankle pair
    hip = 0.489e-4 * (4.5 * (1 + 48 / 22)) ** 2 + 0.098e-4 * (1 + 48 / 22) ** 2 + 0.533e-4
    ankle = 2 * (0.139e-4 * ((1 + 46 / 18) * 4.5) ** 2 + 0.017e-4 * 4.5**2 + 0.169e-4)
    assert model.dof_armature[6] == pytest.approx(hip)
    assert model.dof_armature[6 + 4] == pytest.approx(ankle)
    w = 2 * np.pi * 10
    assert robot.STIFFNESS[0] == pytest.approx(hip * w**2)
    assert robot.DAMPING[0] == pytest.approx(4.0 * hip * w)
    np.testing.assert_allclose(robot.ACTION_SCALE, 0.25 * robot.EFFORT_LIMIT / robot.STIFFNESS)
    assert robot.EFFORT_LIMIT[4] == 50.0 and robot.EFFORT_LIMIT[3] == 139.0


def test_options_and_floor(model):
    assert model.opt.timestep == 0.005
    assert model.opt.iterations == 10 and model.opt.ls_iterations == 20
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert model.geom(FLOOR_NAME).type == mujoco.mjtGeom.mjGEOM_PLANE
    feet = [i for i in range(model.ngeom) if "foot" in model.geom(i).name]
    assert len(feet) == 14 and all(model.geom_condim[i] == 3 and model.geom_priority[i] == 1 for i in feet)


def test_joint_limits_from_mjcf(model):
    knee = model.joint("left_knee_joint")
    np.testing.assert_allclose(knee.range, [-0.087267, 2.8798])


def test_no_self_collision_option():  # collisions=floor is what self_collisions=False was
    m = build_model(SceneConfig(collisions="floor"))
    robot_geoms = [i for i in range(m.ngeom) if m.geom(i).name.endswith("_collision")]
    assert all(m.geom_contype[i] == 0 for i in robot_geoms)


def test_bundled_paths_of_another_checkout_resolve_to_this_install():
    """A checkpoint stores the scene's file paths as absolute paths of the checkout that trained it (the
    shipped base: the training machine's); on another machine they must still find the bundled files."""
    from fast_warp.config_cli import from_dict, to_dict
    from fast_warp.sim.scene import CONTACT_PAIRS_YAML, G1_XML

    stored = to_dict(SceneConfig())
    stored["xml"] = "/some/other/checkout/assets/unitree_g1/g1.xml"
    stored["contact_pairs"] = "/opt/site-packages/fast_warp/data/contact_pairs_g1moves.yaml"
    cfg = from_dict(SceneConfig, stored)
    assert cfg.xml == G1_XML and cfg.contact_pairs == CONTACT_PAIRS_YAML
    # a user's own file is never swapped, even when it is missing (the scene build then names it)
    assert SceneConfig(xml=Path("/missing/my_robot.xml")).xml == Path("/missing/my_robot.xml")
    assert SceneConfig(xml=Path("/missing/unitree_g1/g1.xml")).xml == Path("/missing/unitree_g1/g1.xml")


def test_a_missing_user_file_named_like_the_bundled_one_is_not_swapped(tmp_path):
    # a user's own checkout exists but lacks the file: the build must fail naming it, not load ours
    own = tmp_path / "assets" / "unitree_g1" / "g1.xml"
    assert SceneConfig(xml=own).xml == own
    with pytest.raises(FileNotFoundError, match="sim.scene.xml: no MJCF file at .*g1.xml"):
        build_model(SceneConfig(xml=own))
