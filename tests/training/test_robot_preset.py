"""The robot-side preset end to end on the CPU: 2 iterations with --env.actor_obs robot, its ONNX files
(train.py's and ``fast_warp.export onnx`` of the checkpoint) record the layout, and the sim2sim harness
accepts them without --privileged."""

import pytest

from fast_warp import train
from fast_warp.eval.sim2sim import DeployPolicy
from fast_warp.export.policy import export_checkpoint_onnx
from fast_warp.training.onnx_export import read_metadata


@pytest.mark.slow
def test_two_iterations_of_the_robot_preset(tmp_path):
    argv = [
        "--env.actor_obs",
        "robot",
        "--env.num_worlds",
        "4",
        "--max_iterations",
        "2",
        "--out",
        str(tmp_path),
    ]
    run = train.train(train.parse(argv))
    trained = run / "policy.onnx"
    exported = export_checkpoint_onnx(run / "model_1.pt", tmp_path / "again.onnx")
    for path in (trained, exported):
        meta = read_metadata(path)
        assert meta["actor_obs"] == "robot" and meta["obs_dim"] == "181", path
        policy = DeployPolicy(path)
        assert not policy.estimated and "anchor_pos" not in [t.name for t in policy.layout]
