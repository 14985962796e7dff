"""fast_warp.eval --hold-at-mean: an input ablation that equals the policy train --init_from carries onto a
layout without the held terms, and is refused where it cannot act."""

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
