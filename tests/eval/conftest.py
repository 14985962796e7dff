import importlib.util
from pathlib import Path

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


def export_fresh(path, actor_obs: str, seed: int = 0, com_obs: bool = True):
    """An untrained small MoE actor of the ``actor_obs`` layout (``com_obs`` False: the w.o. CoM
    ablation's, without ref_com/ref_cop), exported with the real metadata."""
    import torch
    from tensordict import TensorDict

    from fast_warp import robot
    from fast_warp.kernels.observations import actor_layout, layout_dim, layout_to_json
    from fast_warp.training.moe import MoEModel
    from fast_warp.training.onnx_export import export_policy_onnx

    torch.manual_seed(seed)
    layout = actor_layout(actor_obs, com_obs)
    obs = TensorDict({"policy": torch.zeros(2, layout_dim(layout))}, [2])
    gauss = {"class_name": "rsl_rl.modules.distribution:GaussianDistribution", "init_std": 1.0}
    actor = MoEModel(obs, {"actor": ["policy"]}, "actor", robot.NUM_JOINTS, hidden_dims=(32, 16),
                     num_experts=2, distribution_cfg=gauss)  # fmt: skip
    meta = {"actor_obs": actor_obs, "com_obs": str(com_obs).lower()}
    return export_policy_onnx(actor, path, obs_layout=layout_to_json(layout), extra_metadata=meta)


@pytest.fixture(scope="session")
def robot_onnx(tmp_path_factory):
    return export_fresh(tmp_path_factory.mktemp("sim2sim") / "robot.onnx", "robot")


@pytest.fixture(scope="session")
def robot_nocom_onnx(tmp_path_factory):
    return export_fresh(tmp_path_factory.mktemp("sim2sim") / "robot_nocom.onnx", "robot", com_obs=False)


@pytest.fixture(scope="session")
def full_onnx(tmp_path_factory):
    return export_fresh(tmp_path_factory.mktemp("sim2sim") / "full.onnx", "full")


EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


@pytest.fixture
def load_example():
    """examples/<name>.py as a module (the examples are scripts, not a package)."""

    def load(name: str):
        spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module

    return load
