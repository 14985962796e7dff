"""fast_warp.eval --hold-at-mean: an input ablation that equals the policy train --init_from carries onto a
layout without the held terms, and is refused where it cannot act."""

from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from fast_warp.eval.__main__ import parse
from fast_warp.eval.policies import HeldInputsPolicy, TorchPolicy, hold_at_mean
from fast_warp.training.layout_transfer import shared_columns, transfer_state
from fast_warp.training.moe import MoEModel

GAUSS = {"class_name": "rsl_rl.modules.distribution:GaussianDistribution", "init_std": 0.7}
LAYOUT = {"a": slice(0, 3), "b": slice(3, 7), "c": slice(7, 10)}


def _model(width: int) -> MoEModel:
    obs = TensorDict({"policy": torch.zeros(2, width)}, [2])
    return MoEModel(
        obs, {"actor": ["policy"]}, "actor", 5, (16, 8), "elu", True, GAUSS, num_experts=3, gate_hidden_dim=5
    )


def test_held_terms_equal_the_policy_carried_onto_a_layout_without_them():
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(1)
    full = _model(10)
    data = torch.randn(256, 10, generator=g) * torch.linspace(0.5, 3.0, 10) + torch.arange(10.0)
    full.update_normalization(TensorDict({"policy": data}, [256]))
    carried = _model(6)
    cols = shared_columns([("a", 3), ("b", 4), ("c", 3)], [("a", 3), ("c", 3)])
    carried.load_state_dict(transfer_state(full.state_dict(), carried.state_dict(), cols, 10), strict=True)

    held = hold_at_mean(TorchPolicy(full, "base"), ["b"], LAYOUT)
    assert isinstance(held, HeldInputsPolicy) and held.name == "base · held b"
    x = torch.randn(9, 10, generator=g) * 5.0  # b's columns far from its mean: they must not matter
    obs = TensorDict({"policy": x.clone()}, [9])
    a_held = held.act(obs)
    a_carried = TorchPolicy(carried).act(TensorDict({"policy": x[:, cols]}, [9]))
    torch.testing.assert_close(a_held, a_carried, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(obs["policy"], x)  # the env's buffer is not written
    assert not torch.allclose(a_held, TorchPolicy(full).act(obs))  # holding b changes the actions


def test_hold_at_mean_refuses_what_it_cannot_hold():
    policy = TorchPolicy(_model(10), "base")
    with pytest.raises(ValueError, match=r"\['d'\] not in this policy's actor layout"):
        hold_at_mean(policy, ["d"], LAYOUT)

    class Exported:  # stands in for an OnnxPolicy
        name = "base"

    with pytest.raises(ValueError, match="needs a checkpoint"):
        hold_at_mean(Exported(), ["a"], LAYOUT)


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--hold-at-mean", "anchor_pos,nope"], "a comma list of distinct actor terms"),
        (["--hold-at-mean", "anchor_pos,anchor_pos"], "a comma list of distinct actor terms"),
        (["--hold-at-mean", ","], "a comma list of distinct actor terms"),
        (["--hold-at-mean", "anchor_pos", "--policy", "base.onnx"], "only for one of our checkpoints"),
        (["--hold-at-mean", "anchor_pos", "--policy", "twist2"], "only for one of our checkpoints"),
    ],
)
def test_the_cli_refuses_bad_terms_and_other_policies(argv, message, capsys):
    with pytest.raises(SystemExit):
        parse(["--policy", "base.pt", "--motions", "bundled:stable", *argv])
    assert message in capsys.readouterr().err


def test_the_cli_reads_a_comma_list():
    args = parse(
        ["--policy", "base.pt", "--motions", "bundled:stable", "--hold-at-mean", "anchor_pos, base_lin_vel"]
    )
    assert args.hold_at_mean == ["anchor_pos", "base_lin_vel"]


def test_an_adapted_residual_actor_holds_at_its_frozen_base_mean(tmp_path):
    from tests.training.test_residual import A, make_obs, make_residual, pretrained_base_checkpoint

    actor = make_residual(pretrained_base_checkpoint(tmp_path / "base.pt"))
    with torch.no_grad():  # a residual that acts, so both paths read the held inputs
        for p in actor.mlp.parameters():
            p.normal_(0.0, 0.1)
    layout = {"a": slice(0, 10), "rest": slice(10, 40)}
    held = hold_at_mean(TorchPolicy(actor), ["a"], layout)
    torch.testing.assert_close(held.values, actor.base.obs_normalizer._mean.reshape(-1)[:10])
    obs = make_obs(8, seed=3)
    moved = obs.clone()
    moved["policy"][:, :10] += 50.0
    a, b = held.act(obs), held.act(moved)
    assert a.shape == (8, A)
    torch.testing.assert_close(a, b)  # what the env observes in "a" no longer matters
    assert not torch.allclose(TorchPolicy(actor).act(obs), TorchPolicy(actor).act(moved))


def test_the_eval_wires_the_held_policy_and_names_it():
    from types import SimpleNamespace

    from fast_warp.eval.__main__ import _held, method_label
    from fast_warp.kernels.observations import ACTOR_LAYOUT

    args = parse(["--policy", "runs/base.pt", "--motions", "bundled:stable", "--hold-at-mean", "anchor_pos"])
    width = sum(t.size for t in ACTOR_LAYOUT)
    env = SimpleNamespace(observer=SimpleNamespace(actor_layout=ACTOR_LAYOUT))
    policy = _held(args, env, TorchPolicy(_model(width), "base"))
    assert isinstance(policy, HeldInputsPolicy)
    assert method_label(args) == "base · held anchor_pos"
    args.name = "mine"
    assert method_label(args) == "mine · held anchor_pos"  # --name never hides the ablation
    args.sim_overrides = {"sim.scene.collisions": "floor"}
    assert method_label(args) == "mine · scene.collisions=floor · held anchor_pos"  # nor the physics
    plain = parse(["--policy", "runs/base.pt", "--motions", "bundled:stable"])
    assert _held(plain, env, policy.policy) is policy.policy and method_label(plain) == "base"


def test_a_term_the_checkpoint_lacks_is_refused_before_the_env_is_built(tmp_path, capsys):
    import json

    from fast_warp.training.checkpoint import save_checkpoint

    layout = {"dim": 6, "terms": [{"name": "base_ang_vel", "start": 0, "size": 3},
                                  {"name": "projected_gravity", "start": 3, "size": 3}]}  # fmt: skip
    path = tmp_path / "robot.pt"
    state = {"actor_state_dict": {}, "critic_state_dict": {}, "optimizer_state_dict": {}}
    save_checkpoint(path, state, config={}, obs_layouts={"policy": json.dumps(layout)}, obs_dims={})
    with pytest.raises(SystemExit):
        parse(["--policy", str(path), "--motions", "bundled:stable", "--hold-at-mean", "anchor_pos"])
    assert "['anchor_pos'] not in" in capsys.readouterr().err


def test_hold_at_mean_acts_in_the_batched_evaluation(tmp_path):
    """End to end through ``fast_warp.eval``'s CLI: the held run is labelled as such and its rollout is
    not the plain one (the held input reaches the policy inside ``evaluate_batched``)."""
    from fast_warp.eval.__main__ import main

    data = Path(__file__).resolve().parents[2] / "fast_warp" / "data"
    clip = data / "motions" / "stable" / "arm_swings.npz"  # --motions takes one clip file
    base = ["--policy", str(data / "checkpoints" / "base.pt"), "--motions", str(clip)]
    plain = main([*base, "--out", str(tmp_path / "plain")])
    held = main([*base, "--hold-at-mean", "joint_pos", "--out", str(tmp_path / "held")])
    assert plain.method == "base" and held.method == "base · held joint_pos"
    assert held.per_motion[0]["mpjpe"] != plain.per_motion[0]["mpjpe"]
