"""Hostile checkpoints: pickled code never runs, stored class names outside the allow-list are refused."""

import os
from pathlib import Path

import pytest
import torch

import fast_warp
from fast_warp.training import checkpoint as ckpt
from fast_warp.training.safe_classes import UnknownClassError, check_classes, resolve_allowed

from . import one_torch_thread  # noqa: F401 (autouse fixture)

BASE = Path(fast_warp.__file__).parent / "data" / "checkpoints" / "base.pt"


class _Payload:
    """Unpickles as ``os.system(cmd)``: what a hostile checkpoint would carry."""

    def __init__(self, cmd: str):
        self.cmd = cmd

    def __reduce__(self):
        return os.system, (self.cmd,)


def _valid(**extra) -> dict:
    state = {"actor_state_dict": {}, "critic_state_dict": {}, "optimizer_state_dict": {}, "iter": 0}
    return {**state, "format_version": ckpt.FORMAT_VERSION, "obs_dims": {"actor": 8}, **extra}


def test_pickled_code_is_refused_and_never_runs(tmp_path):
    marker = tmp_path / "pwned"
    path = tmp_path / "evil.pt"
    torch.save(_valid(infos=_Payload(f"touch {marker}")), path)
    with pytest.raises(ckpt.CheckpointError, match="cannot read checkpoint"):
        ckpt.load_checkpoint(path)
    with pytest.raises(SystemExit, match="cannot read checkpoint"):  # the CLI: one line, no traceback
        ckpt.main(["slim", str(path), str(tmp_path / "out.pt")])
    assert not marker.exists()
    assert not (tmp_path / "out.pt").exists()


@pytest.mark.parametrize(
    "actor",
    [
        {"class_name": "builtins:print"},
        {"class_name": "rsl_rl.models:MLPModel", "distribution_cfg": {"class_name": "os:system"}},
        {"class_name": "fast_warp.training.residual:ResidualModel", "base_cfg": {"class_name": "os:execv"}},
    ],
)
def test_stored_class_outside_allow_list_is_refused(tmp_path, actor):
    path = tmp_path / "cls.pt"
    torch.save(_valid(config={"train_cfg": {"actor": actor}}), path)
    with pytest.raises(UnknownClassError, match=r"is not one of fast_warp's classes") as e:
        ckpt.load_checkpoint(path)
    assert isinstance(e.value, ckpt.CheckpointError) and str(path) in str(e.value)


def test_eval_refuses_print_class_without_calling_it(tmp_path, monkeypatch):
    from tensordict import TensorDict

    from fast_warp.eval.policies import checkpoint_actor

    calls = []
    monkeypatch.setattr("builtins.print", lambda *a, **k: calls.append(a))
    path = tmp_path / "print.pt"
    torch.save(_valid(config={"train_cfg": {"actor": {"class_name": "builtins:print"}}}), path)
    obs = TensorDict({"policy": torch.zeros(2, 8)}, [2])
    with pytest.raises(ckpt.CheckpointError, match="builtins:print"):
        checkpoint_actor(path, obs, 4, torch.device("cpu"))
    assert calls == []


def test_allow_list_checks_loggers_callables_and_algorithms():
    with pytest.raises(UnknownClassError, match="algorithm.class_name"):
        check_classes({"algorithm": {"class_name": "subprocess:Popen"}})
    with pytest.raises(UnknownClassError, match="logger"):
        check_classes({"logger": "builtins.eval"})
    with pytest.raises(UnknownClassError, match="data_augmentation_func"):
        check_classes({"algorithm": {"symmetry_cfg": {"data_augmentation_func": "os:system"}}})
    cls, kwargs = resolve_allowed({"class_name": "rsl_rl.models:MLPModel", "hidden_dims": [4]})
    assert cls.__name__ == "MLPModel" and kwargs == {"hidden_dims": [4]}


def test_fast_runner_validates_train_cfg_before_rsl_rl():
    from fast_warp.training.ppo import FastRunner, build_train_cfg, train_preset

    cfg = build_train_cfg(train_preset("cpu"))
    cfg["algorithm"]["class_name"] = "builtins:print"
    with pytest.raises(UnknownClassError, match="builtins:print"):
        FastRunner(None, cfg)  # refused before the env is even touched


def test_bundled_base_checkpoint_loads_weights_only():
    data = ckpt.load_checkpoint(BASE)
    assert data["slim"] and data["actor_state_dict"] and data["config"]["train"]


def test_checkpoint_naming_adapt_ppo_by_its_old_module_still_loads(tmp_path):
    """Adapted checkpoints of earlier versions store ``fast_warp.training.fast_ppo:AdaptPPO`` (the module
    is now ``adapt_ppo``): they validate, and the name is mapped to today's class."""
    from fast_warp.training.adapt_ppo import AdaptPPO

    old = "fast_warp.training.fast_ppo:AdaptPPO"
    stored = {"train_cfg": {"algorithm": {"class_name": old, "kl_coef": 1e-4}, "actor": {"class_name": old}}}
    path = tmp_path / "old_adapted.pt"
    torch.save(_valid(config=stored), path)
    data = ckpt.load_checkpoint(path)
    new = "fast_warp.training.adapt_ppo:AdaptPPO"
    assert data["config"]["train_cfg"]["algorithm"] == {"class_name": new, "kl_coef": 1e-4}
    assert data["config"]["train_cfg"]["actor"]["class_name"] == new
    assert stored["train_cfg"]["algorithm"]["class_name"] == old  # the caller's dict is left alone
    cls, kwargs = resolve_allowed({"class_name": old, "kl_coef": 1e-4})
    assert cls is AdaptPPO and kwargs == {"kl_coef": 1e-4}
    with pytest.raises(UnknownClassError, match="fast_ppo:FastPPO"):  # only the renamed class, not the module
        check_classes({"algorithm": {"class_name": "fast_warp.training.fast_ppo:FastPPO"}})
