"""Deploy files: ``fast_warp.export onnx`` of a checkpoint, ``fast_warp.export deploy`` to a deploy.yaml
in Unitree's/mjlab's format, and the round trip through the reader and harness of the Unitree policy."""

from pathlib import Path

import numpy as np
import pytest
import yaml

from fast_warp.eval.cpu_rollout import run_external
from fast_warp.eval.external import load_deploy_yaml
from fast_warp.eval.sim2sim import DeployPolicy
from fast_warp.export.__main__ import main
from fast_warp.export.deploy import deploy_terms, observation_terms
from fast_warp.motions.sets import load_motions
from fast_warp.training.onnx_export import read_metadata

from ..eval.conftest import export_fresh
from ..motions.conftest import external

BASE = Path(__file__).resolve().parents[2] / "fast_warp" / "data" / "checkpoints" / "base.pt"


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    d = tmp_path_factory.mktemp("deploy")
    onnx = export_fresh(d / "robot.onnx", "robot", seed=3)
    assert main(["deploy", str(onnx), "--out", str(d / "deploy.yaml")]) == 0
    return onnx, d / "deploy.yaml"


def test_reader_gets_the_metadata_exactly(exported):
    onnx, path = exported
    meta, cfg = read_metadata(onnx), load_deploy_yaml(path)
    f = lambda k: np.array(meta[k].split(","), dtype=np.float64)  # noqa: E731
    pairs = [("stiffness", "stiffness"), ("damping", "damping"), ("action_scale", "scale")]
    pairs += [("default_joint_pos", "default_joint_pos"), ("default_joint_pos", "offset")]
    for ours, theirs in pairs:
        np.testing.assert_array_equal(cfg[theirs], f(ours), err_msg=theirs)
    terms = observation_terms(path)
    assert terms[:3] == [("base_ang_vel", 3), ("motion_anchor_ori_b", 6), ("projected_gravity", 3)]
    assert ("motion_command", 58) in terms and sum(s for _, s in terms) == int(meta["obs_dim"]) == 181
    assert yaml.safe_load(path.read_text())["joint_names"][0] == "left_hip_pitch_joint"


def test_round_trip_through_the_unitree_harness(exported):
    """Gains, pose and action map read back from deploy.yaml drive the same rollout as the metadata."""
    onnx, path = exported
    motion = load_motions("bundled:stable", None)[0]
    a = run_external(DeployPolicy(onnx, deploy_yaml=path), motion, "base_comparison", num_steps=25)
    b = run_external(DeployPolicy(onnx), motion, "base_comparison", num_steps=25)
    assert a.steps == b.steps >= 5
    np.testing.assert_array_equal(a.qpos, b.qpos)


def test_deploy_yaml_is_read_not_ignored(exported, tmp_path):
    onnx, path = exported
    d = yaml.safe_load(path.read_text())
    d["stiffness"] = [2 * k for k in d["stiffness"]]
    d["actions"]["JointPositionAction"]["scale"] = [0.1] * 29
    edited = tmp_path / "deploy.yaml"
    edited.write_text(yaml.safe_dump(d, sort_keys=False))
    p = DeployPolicy(onnx, deploy_yaml=edited)
    np.testing.assert_allclose(p.gains.kp, 2 * DeployPolicy(onnx).gains.kp)
    np.testing.assert_allclose(p.scale, 0.1)
    del d["observations"]["ref_cop"]
    edited.write_text(yaml.safe_dump(d, sort_keys=False))
    with pytest.raises(ValueError, match="do not match"):
        DeployPolicy(onnx, deploy_yaml=edited)


def test_same_keys_as_the_unitree_example(exported):
    ours = yaml.safe_load(exported[1].read_text())
    theirs = yaml.safe_load(external("unitree_mimic_dance1_subject2/deploy.yaml").read_text())
    assert set(theirs) <= set(ours)
    assert set(theirs["actions"]["JointPositionAction"]) == set(ours["actions"]["JointPositionAction"])
    t_term, o_term = next(iter(theirs["observations"].values())), next(iter(ours["observations"].values()))
    assert set(t_term) == set(o_term)
    shared = {"base_ang_vel", "motion_anchor_ori_b", "joint_pos_rel", "joint_vel_rel", "last_action"}
    for k in shared | {"motion_command"}:  # same names, same widths as mjlab's
        assert len(ours["observations"][k]["scale"]) == len(theirs["observations"][k]["scale"]), k


def test_base_velocity_is_not_named_as_mjlabs_imu_velocity():
    assert deploy_terms([("base_lin_vel", 3)]) == [("pelvis_lin_vel_b", 3, ("base_lin_vel",))]


def test_motion_command_merges_consecutive_reference_joints():
    layout = [("joint_pos", 29), ("ref_joint_pos", 29), ("ref_joint_vel", 29), ("ref_joint_pos", 29)]
    assert [(n, s) for n, s, _ in deploy_terms(layout)] == [
        ("joint_pos_rel", 29), ("motion_command", 58), ("ref_joint_pos", 29)
    ]  # fmt: skip


def test_onnx_cli_exports_the_shipped_base(tmp_path, capsys):
    out = tmp_path / "base.onnx"
    assert main(["onnx", str(BASE), "--out", str(out)]) == 0
    meta = read_metadata(out)
    assert meta["actor_obs"] == "full" and meta["obs_dim"] == "187" and meta["checkpoint"] == "base.pt"
    capsys.readouterr()
    assert main(["deploy", str(out), "--out", str(tmp_path / "base.yaml")]) == 0
    assert "note: the policy observes base_lin_vel, anchor_pos" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["onnx", str(BASE), "--out", str(tmp_path / "base.pt")])
    assert "must end in .onnx" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["deploy", str(tmp_path / "missing.onnx"), "--out", str(tmp_path / "d.yaml")])
    assert "no such ONNX file" in capsys.readouterr().err


def test_eval_cli_reads_the_deploy_yaml(exported, tmp_path, capsys):
    from fast_warp.eval.__main__ import main as eval_main

    onnx, path = exported
    res = eval_main(["--policy", str(onnx), "--backend", "mujoco", "--deploy-yaml", str(path),
                     "--out", str(tmp_path)])  # fmt: skip
    assert res.num_motions == 13
    with pytest.raises(SystemExit):
        eval_main(["--policy", str(onnx), "--deploy-yaml", str(path)])
    assert "need --backend mujoco" in capsys.readouterr().err
