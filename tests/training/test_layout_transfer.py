"""Warm start across actor layouts (training/layout_transfer.py, FastRunner.warm_start, train --init_from):
the transferred model equals the old one with the dropped inputs held at their running mean."""

import json

import pytest
import torch
from tensordict import TensorDict

from fast_warp import train
from fast_warp.training.checkpoint import load_checkpoint
from fast_warp.training.layout_transfer import (
    LayoutTransferError,
    layout_terms,
    shared_columns,
    transfer_state,
)
from fast_warp.training.moe import MoEModel

GAUSS = {"class_name": "rsl_rl.modules.distribution:GaussianDistribution", "init_std": 0.7}
OLD = [("a", 3), ("b", 4), ("c", 3)]


def test_shared_columns_keeps_the_remaining_terms_in_order():
    assert shared_columns(OLD, [("a", 3), ("c", 3)]) == [0, 1, 2, 7, 8, 9]
    assert shared_columns(OLD, [("b", 4)]) == [3, 4, 5, 6]
    assert shared_columns(OLD, OLD) == list(range(10))


@pytest.mark.parametrize(
    "new, message",
    [
        ([("a", 3), ("d", 2)], "'d' is not in the checkpoint"),
        ([("a", 3), ("b", 5)], "'b' has 4 columns in the checkpoint, 5 now"),
        ([("c", 3), ("a", 3)], "reorders"),
    ],
)
def test_shared_columns_refuses_what_has_no_weights(new, message):
    with pytest.raises(LayoutTransferError, match=message):
        shared_columns(OLD, new)


def test_layout_terms_reads_the_stored_json():
    terms = [{"name": "a", "start": 0, "size": 3}, {"name": "b", "start": 3, "size": 4}]
    layout = json.dumps({"dim": 7, "terms": terms})
    assert layout_terms(layout) == [("a", 3), ("b", 4)]


def _model(width: int, gate: int | None = 5) -> MoEModel:
    obs = TensorDict({"policy": torch.zeros(2, width)}, [2])
    groups = {"actor": ["policy"]}
    return MoEModel(obs, groups, "actor", 5, (16, 8), "elu", True, GAUSS, num_experts=3, gate_hidden_dim=gate)


def test_transferred_moe_equals_the_old_one_at_the_dropped_terms_mean():
    torch.manual_seed(0)
    old = _model(10)
    g = torch.Generator().manual_seed(1)
    data = torch.randn(256, 10, generator=g) * torch.linspace(0.5, 3.0, 10) + torch.arange(10.0)
    old.update_normalization(TensorDict({"policy": data}, [256]))
    new = _model(6)
    cols = shared_columns(OLD, [("a", 3), ("c", 3)])
    new.load_state_dict(transfer_state(old.state_dict(), new.state_dict(), cols, 10), strict=True)

    x_new = torch.randn(9, 6, generator=g) * 2.0 + 4.0
    x_old = old.obs_normalizer._mean.expand(9, 10).clone()  # dropped term b at its running mean
    x_old[:, cols] = x_new
    old.eval(), new.eval()
    a_old = old(TensorDict({"policy": x_old}, [9]), stochastic_output=False)
    a_new = new(TensorDict({"policy": x_new}, [9]), stochastic_output=False)
    torch.testing.assert_close(a_new, a_old, rtol=1e-5, atol=1e-6)
    assert not torch.allclose(a_new, new(TensorDict({"policy": x_new + 1.0}, [9]), stochastic_output=False))


def test_transfer_state_refuses_another_architecture():
    old, new = _model(10).state_dict(), _model(6).state_dict()
    new["mlp.hidden.0.weight"] = torch.zeros(3, 16, 9)
    with pytest.raises(LayoutTransferError, match="mlp.hidden.0.weight"):
        transfer_state(old, new, shared_columns(OLD, [("a", 3), ("c", 3)]), 10)
    # the gate's width follows the input width unless it is given (train --init_from gives it)
    with pytest.raises(LayoutTransferError, match="mlp.gate.0.weight"):
        transfer_state(_model(10, None).state_dict(), _model(6, None).state_dict(), [0, 1, 2, 7, 8, 9], 10)


TINY = ["--env.num_worlds", "4", "--max_iterations", "1"]


@pytest.mark.slow
def test_init_from_a_full_run_onto_the_robot_layout(tmp_path, capsys):
    full = train.train(train.parse([*TINY, "--out", str(tmp_path / "full")]))
    src = load_checkpoint(full / "model_0.pt")
    argv = [*TINY, "--env.actor_obs", "robot", "--init_from", str(full / "model_0.pt")]
    robot = train.train(train.parse([*argv, "--out", str(tmp_path / "robot")]))
    out = capsys.readouterr().out
    assert "warm start from" in out and "dropped inputs policy.base_lin_vel, policy.anchor_pos" in out
    got = load_checkpoint(robot / "model_1.pt")  # the iteration after the source's 0
    assert got["iter"] == 1 and got["config"]["env"]["actor_obs"] == "robot"
    assert got["obs_dims"]["actor"] == src["obs_dims"]["actor"] - 6
    assert got["obs_dims"]["critic"] == src["obs_dims"]["critic"]


@pytest.mark.slow
def test_zero_iterations_write_the_carried_over_policy_untrained(tmp_path):
    full = train.train(train.parse([*TINY, "--out", str(tmp_path / "full")]))
    src = load_checkpoint(full / "model_0.pt")
    argv = ["--env.num_worlds", "4", "--max_iterations", "0", "--env.actor_obs", "robot"]
    run = train.train(train.parse([*argv, "--init_from", str(full / "model_0.pt"), "--out", str(tmp_path)]))
    got = load_checkpoint(run / "model_0.pt")  # the source's iteration: nothing was trained
    assert (run / "policy.onnx").is_file() and not list(run.glob("events.out.tfevents.*"))
    assert got["slim"] and "env_state" not in got and not got["optimizer_state_dict"]["state"]
    cols = [c for c in range(src["obs_dims"]["actor"]) if c not in range(0, 3) and c not in range(6, 9)]
    a, b = src["actor_state_dict"], got["actor_state_dict"]
    for key in ("mlp.first.weight", "mlp.gate.0.weight"):
        torch.testing.assert_close(b[key], a[key][:, cols], rtol=0, atol=0)
    for key in ("obs_normalizer._mean", "obs_normalizer._var", "obs_normalizer._std"):
        torch.testing.assert_close(b[key], a[key][:, cols], rtol=0, atol=0)
    torch.testing.assert_close(b["mlp.gate.2.weight"], a["mlp.gate.2.weight"])
    torch.testing.assert_close(
        got["critic_state_dict"]["mlp.first.weight"], src["critic_state_dict"]["mlp.first.weight"]
    )


@pytest.mark.slow
def test_a_warm_started_run_resumes_and_bad_sources_are_refused(tmp_path, capsys):
    full = train.train(train.parse([*TINY, "--out", str(tmp_path / "full")]))
    robot = ["--env.num_worlds", "4", "--env.actor_obs", "robot"]
    run = train.train(train.parse([*robot, "--max_iterations", "1", "--init_from", str(full / "model_0.pt"),
                                   "--out", str(tmp_path / "robot")]))  # fmt: skip
    assert "env.actor_obs: 'full' in the checkpoint, 'robot' here" in capsys.readouterr().out
    # the gate keeps the source's width on --resume too (its default follows the input width); a reward
    # the checkpoint never trained on is named, not refused
    wider = ["--env.rewards.sigma_anchor_pos", "0.5", "--max_iterations", "1", "--out", str(tmp_path / "a")]
    again = train.train(train.parse([*robot, *wider, "--resume", str(run / "model_1.pt")]))
    assert load_checkpoint(again / "model_2.pt")["iter"] == 2
    out = capsys.readouterr().out
    assert "differs from the one its --resume checkpoint trained with" in out
    assert "env.rewards.sigma_anchor_pos: 0.3 in the checkpoint, 0.5 here" in out
    assert "env.actor_obs" not in out
    # a layout the source never saw: one line naming the term, no run folder left behind
    with pytest.raises(SystemExit):
        train.train(train.parse(["--env.num_worlds", "4", "--max_iterations", "1", "--init_from",
                                 str(run / "model_1.pt"), "--out", str(tmp_path / "back")]))  # fmt: skip
    err = capsys.readouterr().err
    assert "term 'base_lin_vel' is not in the checkpoint's layout" in err and "--env.actor_obs" in err
    assert not (tmp_path / "back").exists() or not any((tmp_path / "back").iterdir())
    # check_args refuses it already, before the env is built
    with pytest.raises(SystemExit):
        train.check_args(train.parse(["--init_from", str(run / "model_1.pt")]))
    assert "policy observations: term 'base_lin_vel' is not in" in capsys.readouterr().err


def test_zero_iterations_are_accepted_only_with_init_from(tmp_path, capsys):
    cfg = train.parse(["--max_iterations", "0", "--init_from", str(tmp_path / "missing.pt")])
    with pytest.raises(SystemExit):
        train.check_args(cfg)  # passes the iteration check, then the missing file is named
    err = capsys.readouterr().err
    assert "missing.pt" in err and "must be >= 1" not in err
    with pytest.raises(SystemExit):
        train.check_args(train.parse(["--max_iterations", "0", "--init_from", "x.pt", "--max_minutes", "1"]))
    assert "--max_minutes 1.0 with --max_iterations 0" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        train.check_args(train.parse(["--train.actor.gate_hidden_dim", "0"]))
    assert "--train.actor.gate_hidden_dim 0: must be >= 1" in capsys.readouterr().err


def test_init_from_and_resume_together_are_refused(capsys):
    with pytest.raises(SystemExit):
        train.check_args(train.parse(["--resume", "a.pt", "--init_from", "b.pt"]))
    assert "--resume and --init_from: give one of them" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # 0 iterations only carry a policy over
        train.check_args(train.parse(["--max_iterations", "0"]))
    assert "0 only with --init_from" in capsys.readouterr().err
