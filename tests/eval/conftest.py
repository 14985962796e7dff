import numpy as np
import pytest

from fast_warp.eval.external import RefFrames, WorldState


def quat_z(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


@pytest.fixture
def hand_state() -> WorldState:
    """Pelvis yawed by 90°, known joint angles and velocities; torso yawed by 90° as well."""
    qpos = np.zeros(36)
    qpos[0:3] = [1.0, 2.0, 0.7]
    qpos[3:7] = quat_z(np.pi / 2)
    qpos[7:] = np.linspace(-0.5, 0.5, 29)
    qvel = np.zeros(35)
    qvel[0:3] = [0.3, -0.2, 0.1]
    qvel[3:6] = [0.4, -0.8, 1.2]
    qvel[6:] = np.linspace(-2.0, 2.0, 29)
    body_pos = np.zeros((30, 3))
    body_pos[15] = [1.0, 2.0, 1.0]  # torso_link
    body_quat = np.tile(quat_z(np.pi / 2), (30, 1))
    return WorldState(qpos, qvel, body_pos, body_quat)


@pytest.fixture
def hand_ref() -> RefFrames:
    """Root moving +x at 1 m/s (frames 0.02 s apart) while yawing at 0.5 rad/s, root yaw 0 at frame k."""
    dt = 0.02
    yaws = np.array([-0.5 * dt, 0.0, 0.5 * dt])
    body_pos = np.zeros((3, 30, 3))
    body_pos[:, 0] = np.stack([[-dt, 0, 0.75], [0, 0, 0.75], [dt, 0, 0.75]])
    body_pos[:, 15] = body_pos[:, 0] + [0, 0, 0.3]
    body_quat = np.stack([np.tile(quat_z(y), (30, 1)) for y in yaws])
    joint_pos = np.stack([np.full(29, 0.1 * i) for i in range(3)])
    joint_vel = np.stack([np.full(29, 1.0 + i) for i in range(3)])
    return RefFrames(joint_pos, joint_vel, body_pos, body_quat, 2 * dt)
