"""Sim2sim harness: observations from sensors only (vs the simulator-state NumPy port of the actor
kernel), refusal of unsensed terms, conditions (rate, delay, gains, friction, noise) and the CLI."""

from types import SimpleNamespace

import mujoco
import numpy as np
import pytest

from fast_warp import robot
from fast_warp.eval.conditions import Conditions
from fast_warp.eval.cpu_rollout import CpuWorld, ref_frames, run_external
from fast_warp.eval.external import PDGains
from fast_warp.eval.sim2sim import DeployPolicy, Sensors
from fast_warp.kernels.observations import (
    ACTOR_LAYOUT,
    ROBOT_ACTOR_LAYOUT,
    ObsNoiseConfig,
    actor_layout,
    layout_slices,
)
from fast_warp.motions.sets import load_motions
from fast_warp.teleop.observation import RobotState, actor_observation


@pytest.fixture(scope="module")
def motion():
    return load_motions("bundled:stable", None)[10]  # sway_walk_turn: the root moves and turns


def _moved_world(motion, k: int) -> CpuWorld:
    """A world started at frame k and pushed off the reference by a few random PD targets."""
    w = CpuWorld()
    w.reset_to(motion, k)
    rng = np.random.default_rng(0)
    for _ in range(3):
        w.step(motion.joint_pos[k] + rng.normal(0, 0.2, 29))
    mujoco.mj_kinematics(w.model, w.data)  # bodies of the current qpos (the reference port reads them)
    return w


@pytest.mark.parametrize("which", ["robot", "full", "robot_nocom"])
def test_observation_matches_simulator_state_port(which, motion, robot_onnx, full_onnx, robot_nocom_onnx):
    """Sensed terms come from FK of (IMU, encoders) with the pelvis at the origin; the reference port
    (teleop.observation, checked against the Warp kernel) reads the simulator's bodies instead. The
    w.o. CoM ablation's export has no ref_com/ref_cop columns."""
    k = 60
    w = _moved_world(motion, k)
    onnx = {"robot": robot_onnx, "full": full_onnx, "robot_nocom": robot_nocom_onnx}[which]
    p = DeployPolicy(onnx, privileged=which == "full")
    p.last_action = np.linspace(-1, 1, 29)
    ref = ref_frames(motion, k)
    got = p.observation(w.state(), ref)
    f = lambda a: np.asarray(a[k], np.float64)  # noqa: E731
    sample = SimpleNamespace(
        joint_pos=f(motion.joint_pos), joint_vel=f(motion.joint_vel), body_pos_w=f(motion.body_pos_w),
        body_quat_w=f(motion.body_quat_w), body_lin_vel_w=f(motion.body_lin_vel_w),
        body_ang_vel_w=f(motion.body_ang_vel_w), com_w=f(motion.com_w), cop_w=f(motion.cop_w),
    )  # fmt: skip
    full = actor_observation(RobotState.from_data(w.data), sample, p.last_action, robot.DEFAULT_JOINT_POS)
    exp_sl = layout_slices(ACTOR_LAYOUT)
    layout = {"robot": ROBOT_ACTOR_LAYOUT, "full": ACTOR_LAYOUT}.get(which) or actor_layout("robot", False)
    assert got.shape == (sum(t.size for t in layout),)
    for name, sl in layout_slices(layout).items():
        np.testing.assert_allclose(got[sl], full[exp_sl[name]], atol=2e-5, rtol=1e-5, err_msg=name)


def test_sensed_terms_ignore_the_base_position(motion, robot_onnx):
    """The robot-side row of a state and of the same state moved 3 m away: identical (no position read)."""
    w = _moved_world(motion, 30)
    p = DeployPolicy(robot_onnx)
    s = w.state()
    far = type(s)(s.qpos.copy(), s.qvel.copy(), s.body_pos + 3.0, s.body_quat)
    far.qpos[0:3] += 3.0
    far.qvel[0:3] += 1.0  # and a different linear velocity: not sensed either
    np.testing.assert_array_equal(
        p.observation(s, ref_frames(motion, 30)), p.observation(far, ref_frames(motion, 30))
    )
    assert Sensors.of(s).gyro.tolist() == s.qvel[3:6].tolist()


def test_full_layout_refused_without_privileged(full_onnx):
    with pytest.raises(ValueError, match=r"base_lin_vel, anchor_pos.*--env.actor_obs robot.*--privileged"):
        DeployPolicy(full_onnx)
    assert DeployPolicy(full_onnx, privileged=True).name.endswith("(privileged)")


def test_observation_noise(motion, robot_onnx):
    w = _moved_world(motion, 20)
    ref = ref_frames(motion, 20)
    clean = DeployPolicy(robot_onnx).observation(w.state(), ref)
    noisy = DeployPolicy(robot_onnx, obs_noise=1.0, seed=1).observation(w.state(), ref)
    a = ObsNoiseConfig().scale_vector(ROBOT_ACTOR_LAYOUT)
    d = noisy - clean
    assert np.all(np.abs(d) <= a + 1e-6) and np.all(d[a == 0] == 0) and np.all(d[a > 0] != 0)


def test_conditions_validated():
    for kw, msg in [({"physics_hz": 500}, "physics_hz"), ({"action_delay_ms": 25}, r"\[0, 20\]"),
                    ({"action_delay_ms": 3}, "multiple of the 5 ms"), ({"gain_scale": 1.2}, "±10"),
                    ({"friction": 0.2}, "friction"), ({"obs_noise": -1}, "obs_noise")]:  # fmt: skip
        with pytest.raises(ValueError, match=msg):
            Conditions(**kw)
    assert Conditions(1000, action_delay_ms=3).delay_substeps == 3


def test_conditions_world(motion):
    c = Conditions(1000, gain_scale=1.1, friction=0.4)
    w = c.world(PDGains(robot.STIFFNESS, robot.DAMPING, None, robot.DEFAULT_JOINT_POS))
    assert w.model.opt.timestep == 0.001 and w.substeps == 20
    np.testing.assert_allclose(w.model.actuator_gainprm[:, 0], 1.1 * robot.STIFFNESS)
    np.testing.assert_allclose(w.model.actuator_biasprm[:, 2], -1.1 * robot.DAMPING)
    floor = mujoco.mj_name2id(w.model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    foot = mujoco.mj_name2id(w.model, mujoco.mjtObj.mjOBJ_GEOM, "left_foot1_collision")
    assert w.model.geom_friction[floor, 0] == w.model.geom_friction[foot, 0] == 0.4


def test_action_delay_holds_the_previous_target(motion):
    """A 20 ms delay at 200 Hz (the whole control period) = the undelayed world one target behind."""
    targets = [motion.joint_pos[10] + 0.3 * np.sin(np.arange(29) + i) for i in range(3)]
    late, now = Conditions(action_delay_ms=20).world(None), Conditions().world(None)
    late.reset_to(motion, 10)
    now.reset_to(motion, 10)
    now.step(motion.joint_pos[10])
    for i, t in enumerate(targets):
        late.step(t)
        np.testing.assert_array_equal(late.data.qpos, now.data.qpos, err_msg=f"step {i}")
        now.step(t)


def test_run_external_with_conditions(motion, robot_onnx):
    ep = run_external(DeployPolicy(robot_onnx), motion, "base_comparison", num_steps=10,
                      conditions=Conditions(1000, action_delay_ms=7, friction=0.8))  # fmt: skip
    assert ep.steps >= 1 and np.isfinite(ep.qpos).all()


def test_cli(robot_onnx, full_onnx, tmp_path, capsys):
    from fast_warp.eval.__main__ import main, parse

    with pytest.raises(SystemExit):
        parse(["--policy", str(full_onnx), "--friction", "0.5"])
    assert "need --backend mujoco" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        parse(["--policy", "base.pt", "--backend", "mujoco"])
    assert "python -m fast_warp.export onnx base.pt" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        parse(["--policy", str(robot_onnx), "--backend", "mujoco", "--physics-hz", "500"])
    assert "physics_hz 500" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        parse(["--policy", "twist2", "--obs-noise", "1"])
    assert "only for our ONNX exports, not twist2" in capsys.readouterr().err
    assert parse(["--policy", "twist2", "--physics-hz", "1000"]).conditions.substeps == 20
    with pytest.raises(SystemExit):
        parse(["--policy", str(robot_onnx), "--backend", "mujoco", "--num_worlds", "8"])
    assert "--num_worlds: only for the batched env" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--policy", str(full_onnx), "--backend", "mujoco", "--out", str(tmp_path)])
    assert "--privileged" in capsys.readouterr().err
    res = main(["--policy", str(robot_onnx), "--backend", "mujoco", "--physics-hz", "1000",
                "--obs-noise", "1", "--out", str(tmp_path)])  # fmt: skip
    assert "MuJoCo 1000 Hz, noise ×1" in res.method and (tmp_path / "results.json").is_file()


def test_gap_table_rows(robot_onnx, tmp_path):
    from fast_warp.eval.gap.__main__ import CONDITIONS, main, rows

    assert len(rows(quick=False)) == 2 * len(CONDITIONS) and rows(quick=True)[1][:2] == [
        "--physics-hz",
        "1000",
    ]
    table = main(["--policy", str(robot_onnx), "--no-warp", "--quick", "--out", str(tmp_path)])
    assert "MuJoCo 200 Hz" in table and "MuJoCo 1000 Hz" in table
    assert len((tmp_path / "timings.csv").read_text().splitlines()) == 3
    with pytest.raises(SystemExit):
        main(["--policy", "base.pt"])


def test_mujoco_warp_eval_builds_the_onnx_layout(robot_onnx, full_onnx, robot_nocom_onnx):
    """The batched eval of an ONNX export builds its env with the layout the file records."""
    from fast_warp.eval.__main__ import _onnx_layout

    assert _onnx_layout(str(robot_onnx)) == ("robot", True) and _onnx_layout(str(full_onnx)) == ("full", True)
    assert _onnx_layout(str(robot_nocom_onnx)) == ("robot", False)  # EnvConfig(com_aware=False)


def test_privileged_refused_for_a_robot_side_policy(robot_onnx):
    with pytest.raises(ValueError, match="--privileged has no effect"):
        DeployPolicy(robot_onnx, privileged=True)
