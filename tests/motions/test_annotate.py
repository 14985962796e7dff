import mujoco
import numpy as np
import pytest

from fast_warp import robot
from fast_warp.motions.annotate import ContactConfig, annotate, forward_kinematics
from fast_warp.motions.format import MotionFormatError
from fast_warp.npquat import quat_mul, quat_to_rotvec
from fast_warp.sim.scene import build_model

from .conftest import walking_clip


def _axis_angle(axis, angle):
    axis = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    angle = np.asarray(angle, dtype=np.float64)[..., None]
    return np.concatenate([np.cos(angle / 2), np.sin(angle / 2) * axis], axis=-1)


def test_forward_kinematics_matches_mujoco_on_random_configs():
    rng = np.random.default_rng(1)
    model = build_model()
    lo, hi = model.jnt_range[1:, 0], model.jnt_range[1:, 1]
    n = 8
    root_pos = rng.normal(size=(n, 3))
    root_quat = rng.normal(size=(n, 4))
    root_quat /= np.linalg.norm(root_quat, axis=1, keepdims=True)
    joints = rng.uniform(lo, hi, size=(n, robot.NUM_JOINTS))
    body_pos, body_quat, com, foot_points = forward_kinematics(root_pos, root_quat, joints)
    data = mujoco.MjData(model)
    for t in range(n):
        data.qpos[:] = np.concatenate([root_pos[t], root_quat[t], joints[t]])
        mujoco.mj_forward(model, data)
        np.testing.assert_allclose(body_pos[t], data.xpos[1:], atol=1e-10)
        np.testing.assert_allclose(body_quat[t], data.xquat[1:], atol=1e-10)
        np.testing.assert_allclose(com[t], data.subtree_com[1], atol=1e-10)  # CoM == pelvis subtree CoM
        # foot points lie on the foot capsules' surface: distance to the ankle-roll body is bounded
        for side, body in enumerate(robot.FEET_BODIES):
            offset = foot_points[t, side] - data.xpos[robot.body_index(body) + 1]
            assert np.linalg.norm(offset, axis=-1).max() < 0.2
    assert foot_points.shape == (n, 2, 14, 3)


def test_velocities_match_analytic_rigid_motion():
    """Constant joints, root turning at ω about a tilted axis while translating at v."""
    fps, n = 50.0, 50
    t = np.arange(n) / fps
    omega, axis, v = 1.3, np.array([0.2, -0.3, 1.0]), np.array([0.4, -0.2, 0.05])
    root_pos = np.array([0.0, 0.0, 0.8]) + t[:, None] * v
    root_quat = _axis_angle(axis, omega * t)
    joints = np.tile(robot.DEFAULT_JOINT_POS, (n, 1))
    m = annotate(root_pos, root_quat, joints, fps, name="spin")
    w = omega * axis / np.linalg.norm(axis)
    np.testing.assert_allclose(m.body_ang_vel_w, np.broadcast_to(w, m.body_ang_vel_w.shape), atol=1e-5)
    expected = v + np.cross(w, m.body_pos_w - m.body_pos_w[:, :1])  # origin velocity of a rigid body
    inner = slice(1, -1)  # ends are one-sided (first order)
    np.testing.assert_allclose(m.body_lin_vel_w[inner], expected[inner], atol=2e-3 * omega**2)
    np.testing.assert_allclose(m.joint_vel, 0.0, atol=1e-6)
    assert m.preprocessing == []


def test_joint_velocity_of_sinusoids():
    fps, n = 50.0, 100
    t = np.arange(n) / fps
    freq = np.linspace(0.3, 1.5, robot.NUM_JOINTS)
    joints = robot.DEFAULT_JOINT_POS + 0.3 * np.sin(2 * np.pi * freq * t[:, None])
    root_pos = np.tile([0.0, 0.0, 0.76], (n, 1))
    root_quat = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    m = annotate(root_pos, root_quat, joints, fps, name="sine")
    analytic = 0.3 * 2 * np.pi * freq * np.cos(2 * np.pi * freq * t[:, None])
    # central-difference error: A (2πf)^3 dt^2 / 6 ≈ 0.015 rad/s at 1.5 Hz
    np.testing.assert_allclose(m.joint_vel[1:-1], analytic[1:-1], atol=0.02)
    np.testing.assert_allclose(m.joint_pos, joints, atol=1e-6)


def test_resampling_to_50_fps_is_exact_on_linear_and_constant_rate_motion():
    fps, n = 30.0, 31  # one second
    t = np.arange(n) / fps
    root_pos = np.stack([0.5 * t, 0.0 * t, 0.8 + 0.0 * t], 1)
    root_quat = -_axis_angle([0, 0, 1], 2.0 * t)  # negative sign: annotate must keep continuity
    joints = robot.DEFAULT_JOINT_POS + 0.2 * t[:, None]
    m = annotate(root_pos, root_quat, joints, fps, name="resample")
    t50 = np.arange(51) / 50
    assert m.num_frames == 51 and m.fps == 50.0 and m.fps_origin == 30.0
    pelvis = robot.body_index("pelvis")
    np.testing.assert_allclose(m.body_pos_w[:, pelvis, 0], 0.5 * t50, atol=1e-6)
    np.testing.assert_allclose(m.joint_pos, robot.DEFAULT_JOINT_POS + 0.2 * t50[:, None], atol=1e-6)
    q_err = quat_mul(m.body_quat_w[:, pelvis].astype(np.float64), _axis_angle([0, 0, 1], -2.0 * t50))
    np.testing.assert_allclose(np.linalg.norm(quat_to_rotvec(q_err), axis=1), 0.0, atol=1e-5)
    np.testing.assert_allclose(m.body_ang_vel_w[:, pelvis], np.tile([0, 0, 2.0], (51, 1)), atol=1e-4)
    assert "resampled from 30 fps" in m.preprocessing[0]


def _still(joints, height, n=5):
    return np.tile([0.0, 0.0, height], (n, 1)), np.tile([1.0, 0, 0, 0], (n, 1)), np.tile(joints, (n, 1))


def test_contact_and_cop_double_support_single_support_and_flight():
    stand = annotate(*_still(robot.DEFAULT_JOINT_POS, robot.DEFAULT_ROOT_HEIGHT), 50.0, name="stand")
    assert (stand.contact == 1).all()
    _, _, _, feet = forward_kinematics(
        *(a[:1] for a in _still(robot.DEFAULT_JOINT_POS, robot.DEFAULT_ROOT_HEIGHT))
    )
    points = feet[0].reshape(-1, 3)  # both feet: height-weighted centroid, weight 1 - h / band
    weight = np.clip(1.0 - np.maximum(points[:, 2], 0.0) / ContactConfig().cop_height_band, 0.0, 1.0)
    assert 0 < weight.sum() < len(weight)  # the default pose is not perfectly flat: heel and toe differ
    expected = (weight[:, None] * points[:, :2]).sum(0) / weight.sum()
    np.testing.assert_allclose(stand.cop_w[:, :2], np.tile(expected, (5, 1)), atol=1e-6)
    assert abs(expected[1]) < 1e-4  # left/right symmetric
    np.testing.assert_array_equal(stand.cop_w[:, 2], 0.0)

    flight = annotate(*_still(robot.DEFAULT_JOINT_POS, 1.2), 50.0, name="flight")
    assert (flight.contact == 0).all()
    np.testing.assert_allclose(flight.cop_w[:, :2], flight.com_w[:, :2], atol=1e-7)

    lift = robot.DEFAULT_JOINT_POS.copy()
    lift[robot.JOINT_NAMES.index("left_hip_pitch_joint")] = -1.2
    lift[robot.JOINT_NAMES.index("left_knee_joint")] = 1.6
    single = annotate(*_still(lift, robot.DEFAULT_ROOT_HEIGHT), 50.0, name="single")
    np.testing.assert_array_equal(single.contact, np.tile([0.0, 1.0], (5, 1)))
    right_foot = single.body_pos_w[0, robot.body_index("right_ankle_roll_link"), :2]
    assert np.linalg.norm(single.cop_w[0, :2] - right_foot) < 0.1


def test_contact_needs_a_slow_foot():
    root_pos, root_quat, joints = _still(robot.DEFAULT_JOINT_POS, robot.DEFAULT_ROOT_HEIGHT, n=20)
    root_pos[:, 0] = np.arange(20) * 0.03  # whole robot sliding at 1.5 m/s with feet on the ground
    m = annotate(
        root_pos, root_quat, joints, 50.0, name="slide", contact_cfg=ContactConfig(speed_threshold=1.0)
    )
    assert (m.contact == 0).all()


def test_bad_inputs_are_named():
    root_pos, root_quat, joints = walking_clip(10)
    bad_quat = root_quat.copy()
    bad_quat[2] = 0.0
    with pytest.raises(MotionFormatError, match="root_quat: zero quaternion at frame 2"):
        annotate(root_pos, bad_quat, joints, 50.0, name="x")
    bad_joints = joints.copy()
    bad_joints[6, 3] = np.inf
    with pytest.raises(MotionFormatError, match="joint_pos: not finite at frame 6"):
        annotate(root_pos, root_quat, bad_joints, 50.0, name="x")
    with pytest.raises(MotionFormatError, match=r"joint_pos: shape \(10, 23\)"):
        annotate(root_pos, root_quat, joints[:, :23], 50.0, name="x")
