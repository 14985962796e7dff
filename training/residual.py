"""Residual (delta) policy for FAST adaptation: μ(s) = μ_b(s) + μ_r(s) on top of a frozen base actor.

The rsl-rl runner builds only ``actor`` and ``critic``, so the frozen base lives inside this actor model.
Design decisions:
- The residual MLP reads the *base's frozen* observation normaliser, so it sees exactly the inputs the base
  sees; the normaliser is never updated (``update_normalization`` is a no-op), else μ_b would drift.
- The base is kept in eval mode and has ``requires_grad=False``: PPO's optimizer holds its parameters but
  they never get a gradient, so Adam leaves them bit-identical.
- The Gaussian std starts at the base's learned std, so KL(π‖π_b) = 0 at start. ``std_mode`` (STD_MODES):
  "base": it stays the frozen base's (not trainable), so π and π_b share Σ as Proposition 2 assumes and the
  KL is ½ μ_rᵀΣ⁻¹μ_r; "shared": one learnable std, used for π *and* as π_b's Σ in the KL (Proposition 2's
  shared covariance; detached there, so the anchor cannot be lowered by inflating Σ); "learned": a
  trainable std of π only, the KL also penalising its drift from the base's (the behaviour before #18).
- The residual's last layer is zero (π = π_b at start). ``init`` (RESIDUAL_INITS): "orthogonal" makes its
  hidden layers √s-orthogonal (Parseval loss 0 at start), "standard" keeps PyTorch's default Linear init
  for them. Consequence of the zero layer: on the first update only the last layer gets a PPO gradient.
"""

from __future__ import annotations

import copy

import torch
import torch.nn as nn
from rsl_rl.models import MLPModel
from rsl_rl.modules import HiddenState
from rsl_rl.modules.distribution import GaussianDistribution, HeteroscedasticGaussianDistribution
from rsl_rl.utils import unpad_trajectories
from tensordict import TensorDict

from fast_warp.training.adapt_config import RESIDUAL_INITS, STD_MODES
from fast_warp.training.checkpoint import load_checkpoint
from fast_warp.training.parseval import init_parseval_mlp, zero_last_layer
from fast_warp.training.safe_classes import resolve_allowed


def gaussian_kl(
    mean: torch.Tensor, std: torch.Tensor, mean_b: torch.Tensor, std_b: torch.Tensor
) -> torch.Tensor:
    """KL(N(mean, std²) ‖ N(mean_b, std_b²)) for diagonal Gaussians, summed over the last dimension
    (the action dimensions): Σ_i log(σ_b,i/σ_i) + (σ_i² + (μ_i − μ_b,i)²)/(2σ_b,i²) − ½, per sample."""
    var, var_b = std.square(), std_b.square()
    return (torch.log(std_b / std) + (var + (mean - mean_b).square()) / (2.0 * var_b) - 0.5).sum(dim=-1)


def gaussian_std(dist: GaussianDistribution) -> torch.Tensor:
    """The (state-independent) std of a GaussianDistribution module, with its clamping."""
    if dist.std_type == "scalar":
        return dist.std_param.clamp(dist.std_range[0], dist.std_range[1])
    return torch.exp(dist.log_std_param.clamp(dist.log_std_range[0], dist.log_std_range[1]))


def load_actor_state(path: str) -> dict[str, torch.Tensor]:
    """The ``actor_state_dict`` of a (validated) fast_warp checkpoint."""
    return load_checkpoint(path)["actor_state_dict"]


class ResidualModel(MLPModel):
    """Frozen base actor + trainable residual MLP; an rsl-rl 5.5 actor model.

    Args:
        obs, obs_groups, obs_set, output_dim: as for :class:`rsl_rl.models.MLPModel`.
        base_cfg: ``{"class_name": ..., **kwargs}`` of the base actor (the pretraining ``actor`` config).
        base_checkpoint: checkpoint whose ``actor_state_dict`` fills the base. ``None`` when the whole
            adapted actor (base included) is loaded afterwards with ``load_state_dict``.
        hidden_dims, activation: residual MLP (paper: [512, 256, 128], ELU).
        parseval_scale: s of the √s-orthogonal initialisation.
        std_mode: "base" (π's std is the frozen base's), "shared" (one learnable std, π_b's Σ in the KL
            too) or "learned" (π's own learnable std); see the module docstring.
        init: hidden layers "orthogonal" (gain √s) or "standard" (PyTorch default); last layer zero.
    """

    def __init__(
        self,
        obs: TensorDict,
        obs_groups: dict[str, list[str]],
        obs_set: str,
        output_dim: int,
        base_cfg: dict,
        base_checkpoint: str | None = None,
        hidden_dims: tuple[int, ...] | list[int] = (512, 256, 128),
        activation: str = "elu",
        parseval_scale: float = 2.0,
        std_mode: str = "base",
        init: str = "orthogonal",
    ) -> None:
        if std_mode not in STD_MODES:
            raise ValueError(f"std_mode {std_mode!r}: expected one of {STD_MODES}")
        if init not in RESIDUAL_INITS:
            raise ValueError(f"init {init!r}: expected one of {RESIDUAL_INITS}")
        super().__init__(
            obs, obs_groups, obs_set, output_dim, hidden_dims, activation, obs_normalization=False
        )
        base_class, base_kwargs = resolve_allowed(base_cfg, "ResidualModel base_cfg")
        self.base: MLPModel = base_class(obs, obs_groups, obs_set, output_dim, **base_kwargs)
        if base_checkpoint is not None:
            self.base.load_state_dict(load_actor_state(base_checkpoint))
        self.base.requires_grad_(False)
        self.base.eval()

        dist = self.base.distribution
        if not isinstance(dist, GaussianDistribution) or isinstance(
            dist, HeteroscedasticGaussianDistribution
        ):
            raise TypeError("ResidualModel needs a base with a state-independent GaussianDistribution.")
        self.std_mode = std_mode
        self.distribution = copy.deepcopy(dist)  # std starts at the base's learned std
        self.distribution._distribution = None
        self.distribution.requires_grad_(std_mode != "base")  # "base": Adam never sees a gradient for it
        if init == "orthogonal":
            init_parseval_mlp(self.mlp, parseval_scale)
        else:
            zero_last_layer(self.mlp)

        # Filled by forward(): what the loss terms of FastPPO need.
        self.base_mean: torch.Tensor | None = None
        self.residual_mean: torch.Tensor | None = None

    def train(self, mode: bool = True) -> ResidualModel:
        """Set train/eval mode on the residual; the frozen base always stays in eval mode."""
        super().train(mode)
        self.base.eval()  # frozen: no dropout, no normaliser updates, ever
        return self

    def get_latent(
        self, obs: TensorDict, masks: torch.Tensor | None = None, hidden_state: HiddenState = None
    ) -> torch.Tensor:
        """The frozen base's latent for ``obs``, which the residual MLP also reads."""
        return self.base.get_latent(obs, masks, hidden_state)

    def forward(
        self,
        obs: TensorDict,
        masks: torch.Tensor | None = None,
        hidden_state: HiddenState = None,
        stochastic_output: bool = False,
    ) -> torch.Tensor:
        """Action mean μ_b(s) + Δμ(s) (base under no_grad), or a sample of it with ``stochastic_output``."""
        obs = unpad_trajectories(obs, masks) if masks is not None else obs
        with torch.no_grad():
            self.base_mean = self.base(obs)  # deterministic output of a Gaussian = its mean
        self.residual_mean = self.mlp(self.get_latent(obs))
        mean = self.base_mean + self.residual_mean
        if stochastic_output:
            self.distribution.update(mean)
            return self.distribution.sample()
        return mean

    def update_normalization(self, obs: TensorDict) -> None:
        """No-op: the base's normaliser is frozen and the residual has none."""
        pass  # the base's normaliser is frozen; the residual has none of its own

    def base_std(self) -> torch.Tensor:
        """Action std of the frozen base's distribution."""
        return gaussian_std(self.base.distribution)

    def kl_to_base(self) -> torch.Tensor:
        """Per-sample KL(π(·|s) ‖ π_b(·|s)) (summed over action dimensions) for the states of the last
        stochastic forward pass. With std_mode "shared" π_b is N(μ_b, Σ) with π's (detached) Σ."""
        std = self.distribution.std
        if self.std_mode == "shared":
            std = std.detach()
            return gaussian_kl(self.distribution.mean, std, self.base_mean, std)
        return gaussian_kl(self.distribution.mean, std, self.base_mean, self.base_std().expand_as(std))

    def as_jit(self) -> nn.Module:
        """TorchScript-able wrapper of base + residual, for rsl-rl's JIT export."""
        return _JitResidual(self)

    def as_onnx(self, verbose: bool) -> nn.Module:
        """ONNX-exportable wrapper of base + residual, for rsl-rl's ONNX export."""
        return _OnnxResidual(self, verbose)


class _JitResidual(nn.Module):
    """TorchScript export: base + residual on pre-concatenated observations."""

    def __init__(self, model: ResidualModel) -> None:
        super().__init__()
        self.base = model.base.as_jit()
        self.obs_normalizer = copy.deepcopy(model.base.obs_normalizer)
        self.mlp = copy.deepcopy(model.mlp)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.base(x) + self.mlp(self.obs_normalizer(x))

    @torch.jit.export
    def reset(self) -> None:
        pass


class _OnnxResidual(nn.Module):
    """ONNX export: base + residual on pre-concatenated observations (input "obs", output "actions")."""

    is_recurrent: bool = False

    def __init__(self, model: ResidualModel, verbose: bool) -> None:
        super().__init__()
        self.base = model.base.as_onnx(verbose)
        self.obs_normalizer = copy.deepcopy(model.base.obs_normalizer)
        self.mlp = copy.deepcopy(model.mlp)
        self.input_size = model.obs_dim

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.base(x) + self.mlp(self.obs_normalizer(x))

    def get_dummy_inputs(self) -> tuple[torch.Tensor]:
        return (torch.zeros(1, self.input_size),)

    @property
    def input_names(self) -> list[str]:
        return ["obs"]

    @property
    def output_names(self) -> list[str]:
        return ["actions"]
