"""Policies the evaluator can run in our batched env: rsl-rl checkpoints and ONNX exports of ours.

``Policy`` protocol: ``reset(mask)`` (worlds whose episode restarts; recurrent state, none here) and
``act(obs) -> actions`` (the raw action a of the env's ``step``: q* = q̂ + α·a, batched torch on the
env's device). External released controllers (TWIST2, BeyondMimic/mjlab exports) are in
``fast_warp.eval.external``: they need their own observations, gains and pose, and run on CPU MuJoCo.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np
import torch
from tensordict import TensorDict

from fast_warp.training.config import OBS_GROUPS

if TYPE_CHECKING:
    from fast_warp.env.config import EnvConfig

EXTERNAL_NAMES = ("twist2", "unitree_mimic")


@runtime_checkable
class Policy(Protocol):
    """What ``evaluate_in_env`` drives: a name, ``reset(mask)`` at episode starts and ``act(obs)``
    mapping the env's observation TensorDict to (num_envs, 29) actions.
    """

    name: str

    def reset(self, mask: torch.Tensor) -> None:
        """Start new episodes in the worlds where ``mask`` (num_envs,) bool is True."""

    def act(self, obs: TensorDict) -> torch.Tensor:
        """Actions (num_envs, 29) for the env's observations ``obs``."""


class TorchPolicy:
    """Any callable actor (an rsl-rl ``MLPModel``/``MoEModel``/residual model) in eval mode."""

    def __init__(self, actor: torch.nn.Module, name: str = "policy"):
        self.actor, self.name = actor.eval(), name

    def reset(self, mask: torch.Tensor) -> None:
        """Reset the actor's recurrent state of the worlds in ``mask``, if it has any."""
        if hasattr(self.actor, "reset"):
            self.actor.reset(mask)

    @torch.no_grad()
    def act(self, obs: TensorDict) -> torch.Tensor:
        """Actions (num_envs, 29) of the actor for ``obs``."""
        return self.actor(obs)


def checkpoint_actor(
    path: str | Path, obs: TensorDict, num_actions: int, device: torch.device
) -> torch.nn.Module:
    """Rebuild the actor of a fast_warp checkpoint (pretrained or adapted) and load its weights."""
    from fast_warp.config_cli import from_dict
    from fast_warp.training.checkpoint import load_checkpoint
    from fast_warp.training.ppo import TrainConfig, build_train_cfg, train_preset
    from fast_warp.training.safe_classes import resolve_allowed

    data = load_checkpoint(path)
    _check_actor_width(path, data, obs)
    cfg = data.get("config") or {}
    if "train_cfg" in cfg:  # adaptation runs store the full rsl-rl cfg (residual actors included)
        actor_cfg = cfg["train_cfg"]["actor"]
    else:
        train = from_dict(TrainConfig, cfg["train"], strict=False) if "train" in cfg else train_preset("cpu")
        actor_cfg = build_train_cfg(train)["actor"]
    actor_class, kwargs = resolve_allowed(actor_cfg, f"{path}: actor config")
    # A residual actor's state dict holds its frozen base too: the base checkpoint it was adapted
    # from (a path on the training machine) is not needed, and may not exist here.
    kwargs = {k: v for k, v in kwargs.items() if k != "base_checkpoint"}
    actor = actor_class(obs, OBS_GROUPS, "actor", num_actions, **kwargs)
    actor.load_state_dict(data["actor_state_dict"])
    return actor.to(device).eval()


def _check_actor_width(path: str | Path, data: dict, obs: TensorDict) -> None:
    """Refuse, by name, an env whose actor rows are not the ones the checkpoint was trained on."""
    import json

    stored = (data.get("obs_layouts") or {}).get("policy")
    if stored is None:
        return
    layout = json.loads(stored)
    want, got = layout["dim"], obs["policy"].shape[-1]
    if want != got:
        raise ValueError(
            f"{path}: trained on {want}-column actor observations, this env builds {got} "
            f"(terms stored: {[t['name'] for t in layout['terms']]}); a checkpoint from an "
            "older layout (e.g. a w.o. CoM run that still observed ref_com/ref_cop) needs that version"
        )


def stored_env_config(path: str | Path) -> EnvConfig | None:
    """The env config a checkpoint was trained with (None: an ONNX export, or a checkpoint without one)."""
    from fast_warp.config_cli import from_dict
    from fast_warp.env.config import EnvConfig
    from fast_warp.training.checkpoint import load_checkpoint

    if Path(path).suffix == ".onnx":
        return None
    env = (load_checkpoint(path).get("config") or {}).get("env")
    return None if env is None else from_dict(EnvConfig, env, strict=False)


class OnnxPolicy:
    """One of our ONNX exports (input ``obs`` = the env's ``policy`` group, output raw actions)."""

    def __init__(self, path: str | Path, device: torch.device | str = "cpu"):
        import onnxruntime as ort

        self.path, self.name, self.device = Path(path), Path(path).stem, torch.device(device)
        self.session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        self.input_name = self.session.get_inputs()[0].name
        self.obs_dim = int(self.session.get_inputs()[0].shape[-1])

    def reset(self, mask: torch.Tensor) -> None:
        """No-op: the exported policies are feed-forward."""
        pass

    def act(self, obs: TensorDict) -> torch.Tensor:
        """Actions (num_envs, 29) for ``obs['policy']``, run on the CPU and moved to the policy's device."""
        x = obs["policy"].detach().to("cpu", torch.float32).numpy()
        if x.shape[-1] != self.obs_dim:
            raise ValueError(
                f"{self.path}: expects {self.obs_dim}-d observations, the env gives {x.shape[-1]}"
            )
        (a,) = self.session.run(None, {self.input_name: np.ascontiguousarray(x)})
        return torch.as_tensor(a, device=self.device)


class HeldInputsPolicy:
    """An input ablation: ``policy`` with the actor columns ``cols`` held at ``values`` (the actor
    normaliser's running mean), whatever the env observes there. This is the policy that
    ``train --init_from`` carries onto a layout without those terms, without building that layout.
    """

    def __init__(self, policy: TorchPolicy, cols: torch.Tensor, values: torch.Tensor, terms: list[str]):
        self.policy, self.cols, self.values = policy, cols, values
        self.name = f"{policy.name} · held {'+'.join(terms)}"

    def reset(self, mask: torch.Tensor) -> None:
        """Reset the wrapped policy's worlds in ``mask``."""
        self.policy.reset(mask)

    @torch.no_grad()
    def act(self, obs: TensorDict) -> torch.Tensor:
        """The wrapped policy's actions with the held columns overwritten (the env's buffer is untouched)."""
        x = obs["policy"].clone()
        x[:, self.cols] = self.values
        held = obs.clone(recurse=False)
        held["policy"] = x
        return self.policy.act(held)


def _running_mean(actor: torch.nn.Module) -> torch.Tensor | None:
    """Running mean of the normaliser the actor's inputs pass through: its own, or for an adapted
    residual actor (which normalises nothing itself) its frozen base's, which base and residual share."""
    for model in (actor, getattr(actor, "base", None)):
        mean = getattr(getattr(model, "obs_normalizer", None), "_mean", None)
        if mean is not None:
            return mean
    return None


def hold_at_mean(policy: Policy, terms: list[str], layout: dict[str, slice]) -> HeldInputsPolicy:
    """Wrap a checkpoint policy so that the actor terms ``terms`` (names of ``layout``, the env's actor
    layout slices) read the actor normaliser's running mean. Refuses ONNX exports (no normaliser
    statistics outside the graph), unknown terms and actors without a running-mean normaliser.
    """
    if not isinstance(policy, TorchPolicy):
        raise ValueError(f"--hold-at-mean needs a checkpoint (.pt), not {policy.name!r}: an ONNX export "
                         "keeps its normaliser inside the graph")  # fmt: skip
    unknown = [t for t in terms if t not in layout]
    if unknown:
        raise ValueError(f"--hold-at-mean: {unknown} not in this policy's actor layout {list(layout)}")
    mean = _running_mean(policy.actor)
    if mean is None:
        raise ValueError("--hold-at-mean: this actor has no running-mean observation normaliser")
    cols = torch.cat([torch.arange(layout[t].start, layout[t].stop) for t in terms]).to(mean.device)
    return HeldInputsPolicy(policy, cols, mean.reshape(-1)[cols].clone(), terms)


def load_policy(spec: str, obs: TensorDict, num_actions: int, device: torch.device) -> Policy:
    """``*.onnx`` → OnnxPolicy, any other file → rsl-rl checkpoint (TorchPolicy)."""
    path = Path(spec)
    if path.suffix == ".onnx":
        return OnnxPolicy(path, device)
    return TorchPolicy(checkpoint_actor(path, obs, num_actions, device), name=path.stem)
