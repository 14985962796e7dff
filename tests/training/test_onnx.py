import json

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch
from tensordict import TensorDict

from fast_warp import robot
from fast_warp.training.moe import MoEModel
from fast_warp.training.onnx_export import export_policy_onnx, max_abs_error, read_metadata

GAUSS = {"class_name": "rsl_rl.modules.distribution:GaussianDistribution", "init_std": 1.0}


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    torch.manual_seed(0)
    n, d = 64, 20
    obs = TensorDict({"policy": torch.randn(n, d) * 3 + 1, "critic": torch.randn(n, 30)}, [n])
    actor = MoEModel(obs, {"actor": ["policy"], "critic": ["critic"]}, "actor", robot.NUM_JOINTS,
                     hidden_dims=[32, 16, 8], num_experts=4, obs_normalization=True,
                     distribution_cfg=GAUSS)  # fmt: skip
    actor.update_normalization(obs)  # non-trivial normaliser so it is part of what is checked
    layout = {"joint_pos": [0, 10], "joint_vel": [10, 20]}
    path = export_policy_onnx(actor, tmp_path_factory.mktemp("onnx") / "policy.onnx", obs_layout=layout)
    return actor, path, layout


def test_onnx_matches_torch_for_any_batch(exported):
    actor, path, _ = exported
    for batch in (1, 5, 33):
        assert max_abs_error(path, actor, torch.randn(batch, 20) * 3) < 1e-5
    # the mean action only, without sampling noise
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    x = torch.randn(4, 20)
    (y,) = sess.run(None, {"obs": x.numpy()})
    with torch.no_grad():
        np.testing.assert_allclose(y, actor(TensorDict({"policy": x}, [4])).numpy(), atol=1e-5)


def test_batch_axis_is_dynamic(exported):
    _, path, _ = exported
    dims = onnx.load(str(path)).graph.input[0].type.tensor_type.shape.dim
    assert not dims[0].HasField("dim_value") and dims[1].dim_value == 20


def test_metadata(exported):
    _, path, layout = exported
    meta = read_metadata(path)
    assert meta["joint_names"].split(",") == list(robot.JOINT_NAMES)
    for key, ref in (("default_joint_pos", robot.DEFAULT_JOINT_POS), ("stiffness", robot.STIFFNESS),
                     ("damping", robot.DAMPING), ("action_scale", robot.ACTION_SCALE)):  # fmt: skip
        np.testing.assert_array_equal(np.array(meta[key].split(","), dtype=np.float64), ref)
    assert int(meta["obs_dim"]) == 20 and json.loads(meta["observation_layout"]) == layout
