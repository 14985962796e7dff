"""The NumPy actor observation and the streamed reference against the project's own definitions."""

import mujoco
import numpy as np
import pytest
import warp as wp

from fast_warp import robot
from fast_warp.kernels.observations import ACTOR_LAYOUT, ObservationWriter, ObsInputs, layout_slices
from fast_warp.motions.annotate import forward_kinematics
from fast_warp.motions.format import load_motion
from fast_warp.teleop.observation import ACTOR_DIM, RobotState, actor_observation
from fast_warp.teleop.reference import Alignment, Kinematics, Pose, StreamBuffer
from fast_warp.teleop.schema import Frame
from fast_warp.teleop.source import resolve_motion_path
from fast_warp.teleop.world import TeleopWorld

DT_NS = 20_000_000


@pytest.fixture(scope="module")
def motion():
    return load_motion(resolve_motion_path("walk_in_place"))


def _frame(m, i: int) -> Frame:
    return Frame(m.body_pos_w[i, 0], m.body_quat_w[i, 0], m.joint_pos[i], seq=i, timestamp_ns=i * DT_NS)


def _moving_robot(seed: int = 0) -> RobotState:
    world = TeleopWorld()
    rng = np.random.default_rng(seed)
    d = world.data
    q = rng.normal(size=4)
    d.qpos[0:3] = [0.3, -0.2, 0.7]
    d.qpos[3:7] = q / np.linalg.norm(q)
    d.qpos[7:] = robot.DEFAULT_JOINT_POS + 0.2 * rng.normal(size=29)
    d.qvel[:] = rng.normal(size=35)
    mujoco.mj_forward(world.model, d)
    # the free joint's velocities are the pelvis origin's: world linear, local angular
    v = np.zeros(6)
    mujoco.mj_objectVelocity(world.model, d, mujoco.mjtObj.mjOBJ_XBODY, 1, v, 0)
    np.testing.assert_allclose(v[3:], d.qvel[0:3], atol=1e-9)
    np.testing.assert_allclose(v[:3], d.xmat[1].reshape(3, 3) @ d.qvel[3:6], atol=1e-9)
    return RobotState.from_data(d)


def test_matches_the_warp_observation_kernel(motion):
    buf = StreamBuffer()
    buf.push(_frame(motion, 40), new_stream=True)
    ref = Alignment(0.7, np.array([0.5, -0.3, 0.0])).apply(buf.push(_frame(motion, 41), new_stream=False))
    s = _moving_robot()
    rng = np.random.default_rng(3)
    last, default = rng.normal(size=29), robot.DEFAULT_JOINT_POS + 0.05 * rng.normal(size=29)
    ours = actor_observation(s, ref, last, default)

    r = s.body_quat[0]
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, r)
    lin = np.vstack([np.zeros(3), s.qvel[0:3], np.zeros((29, 3))])  # (31, 3): only the root is read
    ang = np.vstack([np.zeros(3), rot.reshape(3, 3) @ s.qvel[3:6], np.zeros((29, 3))])
    world_pos = np.vstack([np.zeros(3), s.body_pos])
    world_quat = np.vstack([[1.0, 0, 0, 0], s.body_quat])
    a = lambda x, t=float: wp.array(np.asarray(x, np.float32)[None], dtype=t, device="cpu")  # noqa: E731
    v3, q = wp.vec3, wp.quat
    inputs = ObsInputs(
        qpos=a(s.qpos), qvel=a(s.qvel), xpos=a(world_pos, v3), xquat=a(world_quat, q),
        body_lin_vel=a(lin, v3), body_ang_vel=a(ang, v3), com=a(np.zeros(3), v3), cop=a(np.zeros(3), v3),
        contact=a(np.zeros(2)), last_action=a(last), default_joint_pos=a(default),
        ref_joint_pos=a(ref.joint_pos), ref_joint_vel=a(ref.joint_vel), ref_body_pos=a(ref.body_pos_w, v3),
        ref_body_quat=a(ref.body_quat_w, q), ref_body_lin_vel=a(ref.body_lin_vel_w, v3),
        ref_body_ang_vel=a(ref.body_ang_vel_w, v3), ref_com=a(ref.com_w, v3), ref_cop=a(ref.cop_w, v3),
        ref_contact=a(ref.contact),
    )  # fmt: skip
    out = wp.zeros((1, ACTOR_DIM), dtype=float, device="cpu")
    ObservationWriter(inputs).write_actor(out, 0, noise=False)
    kernel = out.numpy()[0]
    assert ours.shape == (ACTOR_DIM,) and ours.dtype == np.float32
    for name, sl in layout_slices(ACTOR_LAYOUT).items():
        np.testing.assert_allclose(ours[sl], kernel[sl], atol=2e-5, rtol=1e-5, err_msg=name)
    assert np.abs(ours).max() > 0.1  # a non-trivial row


def test_kinematics_match_annotate():
    rng = np.random.default_rng(1)
    q = rng.normal(size=4)
    pose = Pose(
        np.array([0.3, -0.2, 0.8]), q / np.linalg.norm(q), robot.DEFAULT_JOINT_POS + rng.normal(size=29) * 0.2
    )
    ref = forward_kinematics(pose.root_pos[None], pose.root_quat[None], pose.joint_pos[None])
    for got, want in zip(Kinematics()(pose), ref, strict=True):
        np.testing.assert_allclose(got, want[0], atol=1e-12)


def test_stream_velocities_are_backward_differences(motion):
    """Streamed frames at 50 fps (with a dropped one) → the motion's own backward differences."""
    buf = StreamBuffer()
    for i in (10, 11, 13):
        s = buf.push(_frame(motion, i), new_stream=i == 10)
    dt = 2 * DT_NS / 1e9  # frame 12 was lost: the difference spans both intervals
    np.testing.assert_allclose(s.joint_vel, (motion.joint_pos[13] - motion.joint_pos[11]) / dt, atol=1e-4)
    np.testing.assert_allclose(
        s.body_lin_vel_w, (motion.body_pos_w[13] - motion.body_pos_w[11]) / dt, atol=1e-3
    )
    np.testing.assert_allclose(s.body_pos_w, motion.body_pos_w[13], atol=1e-5)
    np.testing.assert_allclose(s.com_w, motion.com_w[13], atol=1e-5)
    # ~ the library's central-difference angular velocity at the interval's midpoint (frame 12)
    np.testing.assert_allclose(s.body_ang_vel_w[0], motion.body_ang_vel_w[12, 0], atol=0.05)
    first = StreamBuffer().push(_frame(motion, 10), new_stream=True)
    assert not first.joint_vel.any() and not first.body_lin_vel_w.any()  # no predecessor: at rest


def test_alignment_reroots_under_the_robot(motion):
    s = StreamBuffer().push(_frame(motion, 20), new_stream=True)
    robot_pos, yaw = np.array([2.0, -1.0, 0.7]), 1.2
    al = Alignment.onto(s.pose, robot_pos, np.array([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]))
    t = al.apply(s)
    np.testing.assert_allclose(t.body_pos_w[0, :2], robot_pos[:2], atol=1e-9)
    np.testing.assert_allclose(t.body_pos_w[0, 2], s.body_pos_w[0, 2], atol=1e-9)  # height kept
    w, x, y, z = t.body_quat_w[0]
    np.testing.assert_allclose(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)), yaw, atol=1e-9)
    # rigid: distances between bodies are unchanged
    np.testing.assert_allclose(
        np.linalg.norm(t.body_pos_w - t.body_pos_w[0], axis=1),
        np.linalg.norm(s.body_pos_w - s.body_pos_w[0], axis=1),
    )


def test_composer_blends_after_holds_and_stands_safely(motion):
    from fast_warp.teleop.reference import ReferenceComposer
    from fast_warp.teleop.states import State, StateConfig

    cfg = StateConfig(recover_blend_s=0.1, hold_blend_max_s=0.1, safe_blend_s=0.1)
    buf = StreamBuffer()
    origin, ident = np.array([0.0, 0.0, 0.76]), np.array([1.0, 0, 0, 0])
    c = ReferenceComposer(cfg, buf, origin, ident, tick_s=0.02)
    np.testing.assert_allclose(c.command(State.WAITING, 0).joint_pos, robot.DEFAULT_JOINT_POS)
    buf.push(_frame(motion, 30), new_stream=True)
    c.on_transition(State.WAITING, State.RECOVERING, 0, origin, ident, 0.0)
    w0 = c.command(State.RECOVERING, 0)
    np.testing.assert_allclose(w0.joint_pos, robot.DEFAULT_JOINT_POS)  # a blend starts where we are
    mid = c.command(State.RECOVERING, 50 * 1_000_000).joint_pos
    assert (
        0.1
        < np.abs(mid - robot.DEFAULT_JOINT_POS).sum()
        < np.abs(motion.joint_pos[30] - robot.DEFAULT_JOINT_POS).sum()
    )
    c.on_transition(State.RECOVERING, State.TRACKING, 100 * 1_000_000, origin, ident, 0.1)
    live = c.command(State.TRACKING, 100 * 1_000_000)
    assert c.pure_stream and np.allclose(live.joint_pos, motion.joint_pos[30], atol=1e-6)
    np.testing.assert_allclose(live.body_pos_w[0, :2], 0.0, atol=1e-9)  # re-rooted under the robot
    held = c.command(State.HOLDING, 120 * 1_000_000)
    assert not held.joint_vel.any() and np.allclose(held.joint_pos, live.joint_pos)
    # a one-tick hold: the next frame is used on the tick it arrives
    buf.push(_frame(motion, 32), new_stream=False)
    c.on_transition(State.HOLDING, State.TRACKING, 140 * 1_000_000, origin, ident, 0.02)
    assert np.allclose(c.command(State.TRACKING, 140 * 1_000_000).joint_pos, motion.joint_pos[32], atol=1e-6)
    # a long hold blends: part of the way on the first tick
    c.command(State.HOLDING, 160 * 1_000_000)
    buf.push(_frame(motion, 45), new_stream=False)
    c.on_transition(State.HOLDING, State.TRACKING, 240 * 1_000_000, origin, ident, 0.08)
    first = c.command(State.TRACKING, 240 * 1_000_000)
    assert not c.pure_stream and not np.allclose(first.joint_pos, motion.joint_pos[45], atol=1e-3)
    # silence: blend to the safe stand, at the robot's place and heading
    c.on_transition(State.TRACKING, State.STALE, 300 * 1_000_000, np.array([1.0, 2.0, 0.7]), ident, 0.0)
    stand = c.command(State.STALE, 400 * 1_000_000)
    np.testing.assert_allclose(stand.joint_pos, robot.DEFAULT_JOINT_POS, atol=1e-12)
    np.testing.assert_allclose(stand.body_pos_w[0], [1.0, 2.0, 0.76], atol=1e-12)
