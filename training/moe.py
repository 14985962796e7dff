"""Mixture-of-experts actor/critic for rsl-rl 5.5 (FAST appendix "Model details").

E expert MLPs (ELU, linear head) and a gating MLP (one ELU hidden layer of half the input size, softmax
over experts) read the same normalised observation; the output is sum_e g_e(x) * expert_e(x).
All experts run together: their weights are stacked as (E, in, out) tensors, so every layer is one
batched matmul, never a Python loop over experts.

``MoEModel`` subclasses rsl-rl's ``MLPModel`` and only swaps ``self.mlp``, so observation
normalisation, the Gaussian head (state-independent std), log-prob / entropy / KL and the JIT/ONNX
wrappers of rsl-rl keep working unchanged.
"""

from __future__ import annotations

import math

import torch
import torch.nn as nn
from rsl_rl.models import MLPModel
from rsl_rl.utils import resolve_nn_activation
from tensordict import TensorDict

from fast_warp.training.normalizer import DEFAULT_CLIP, DEFAULT_STD_FLOOR, make_robust


class ExpertLinear(nn.Module):
    """E independent affine layers y_e = x_e W_e + b_e, stored as weight (E, in, out), bias (E, 1, out)."""

    def __init__(self, num_experts: int, in_dim: int, out_dim: int) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.empty(num_experts, in_dim, out_dim))
        self.bias = nn.Parameter(torch.empty(num_experts, 1, out_dim))
        # Same distribution nn.Linear uses (kaiming-uniform a=sqrt(5) == U(±1/sqrt(fan_in))), per expert.
        bound = 1.0 / math.sqrt(in_dim)
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)

    def extra_repr(self) -> str:
        """Shape summary for ``print(module)``."""
        e, i, o = self.weight.shape
        return f"experts={e}, in_features={i}, out_features={o}"

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x: (E, B, in) -> (E, B, out)."""
        return torch.baddbmm(self.bias, x, self.weight)

    def forward_shared(self, x: torch.Tensor) -> torch.Tensor:
        """Same input for every expert, x: (B, in) -> (E, B, out) as a single (B, in) @ (in, E*out) matmul."""
        e, i, o = self.weight.shape
        w = self.weight.permute(1, 0, 2).reshape(i, e * o)
        y = torch.addmm(self.bias.reshape(e * o), x, w)  # fused bias; bf16 under autocast
        return y.reshape(x.shape[0], e, o).transpose(0, 1)  # strided view, bmm-compatible without a copy


class MixtureOfExperts(nn.Module):
    """Gated mixture of E MLP experts; drop-in for rsl-rl's ``MLP``: (B, in) -> (B, out)."""

    def __init__(
        self,
        input_dim: int,
        output_dim: int,
        hidden_dims: tuple[int, ...] | list[int] = (512, 256, 128),
        num_experts: int = 12,
        gate_hidden_ratio: float = 0.5,
        activation: str = "elu",
        gate_hidden_dim: int | None = None,
    ) -> None:
        super().__init__()
        if num_experts < 1 or len(hidden_dims) < 1:
            raise ValueError("MixtureOfExperts needs at least one expert and one hidden layer.")
        self.num_experts = num_experts
        dims = [input_dim, *hidden_dims]
        self.first = ExpertLinear(num_experts, dims[0], dims[1])
        self.hidden = nn.ModuleList(
            [ExpertLinear(num_experts, a, b) for a, b in zip(dims[1:-1], dims[2:], strict=True)]
        )
        self.head = ExpertLinear(num_experts, dims[-1], output_dim)
        self.act = resolve_nn_activation(activation)
        gate_hidden = gate_hidden_dim or max(1, round(input_dim * gate_hidden_ratio))
        self.gate = nn.Sequential(
            nn.Linear(input_dim, gate_hidden),
            resolve_nn_activation(activation),
            nn.Linear(gate_hidden, num_experts),
        )

    def gate_weights(self, x: torch.Tensor) -> torch.Tensor:
        """Softmax mixture weights (B, E); at least fp32 so they sum to 1 even under bf16 autocast."""
        logits = self.gate(x)
        if logits.dtype == torch.bfloat16 or logits.dtype == torch.float16:
            logits = logits.float()
        return torch.softmax(logits, dim=-1)

    def expert_outputs(self, x: torch.Tensor) -> torch.Tensor:
        """Every expert's output, (E, B, out)."""
        h = self.act(self.first.forward_shared(x))
        for layer in self.hidden:
            h = self.act(layer(h))
        return self.head(h)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Gate-weighted sum of the expert outputs: (batch, in) -> (batch, out)."""
        y = self.expert_outputs(x)
        g = self.gate_weights(x).to(y.dtype)
        return torch.einsum("be,ebo->bo", g, y)

    @torch.no_grad()
    def gate_stat_tensors(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        """``gate_stats`` as 0-dim tensors on the device (no host read)."""
        g = self.gate_weights(x)
        load = g.mean(0)
        stats = {
            "gate_entropy": -(g * torch.log(g.clamp_min(1e-12))).sum(-1).mean(),
            "expert_load_max": load.max(),
        }
        stats.update({f"expert_load_{e}": v for e, v in enumerate(load.unbind())})
        return stats

    def gate_stats(self, x: torch.Tensor) -> dict[str, float]:
        """Mean gate entropy (nats; log E = uniform) and expert load (mean weight per expert) for logging."""
        stats = self.gate_stat_tensors(x)
        return dict(zip(stats, torch.stack(list(stats.values())).tolist(), strict=True))


class MoEModel(MLPModel):
    """rsl-rl model whose MLP is a ``MixtureOfExperts``; use as actor or critic via
    ``class_name="fast_warp.training.moe:MoEModel"``."""

    def __init__(
        self,
        obs: TensorDict,
        obs_groups: dict[str, list[str]],
        obs_set: str,
        output_dim: int,
        hidden_dims: tuple[int, ...] | list[int] = (512, 256, 128),
        activation: str = "elu",
        obs_normalization: bool = False,
        distribution_cfg: dict | None = None,
        num_experts: int = 12,
        gate_hidden_ratio: float = 0.5,
        obs_clip: float | None = DEFAULT_CLIP,
        obs_std_floor: float = DEFAULT_STD_FLOOR,
        gate_hidden_dim: int | None = None,
    ) -> None:
        # The parent builds a plain MLP that we replace; hidden dims [1] keep that throwaway MLP tiny.
        super().__init__(
            obs, obs_groups, obs_set, output_dim, [1], activation, obs_normalization, distribution_cfg
        )
        mlp_output_dim = self.distribution.input_dim if self.distribution is not None else output_dim
        if not isinstance(mlp_output_dim, int):
            raise ValueError("MoEModel supports distributions with a flat (int) input_dim only.")
        self.mlp = MixtureOfExperts(
            self._get_latent_dim(),
            mlp_output_dim,
            hidden_dims,
            num_experts,
            gate_hidden_ratio,
            activation,
            gate_hidden_dim,
        )
        if self.distribution is not None:
            self.distribution.init_mlp_weights(self.mlp)
        make_robust(self, obs_clip, obs_std_floor)

    @torch.no_grad()
    def gate_stats(self, obs: TensorDict) -> dict[str, float]:
        """Gate entropy / expert load on a batch of observations (normalised like the forward pass)."""
        return self.mlp.gate_stats(self.get_latent(obs))

    def gate_stat_tensors(self, obs: TensorDict) -> dict[str, torch.Tensor]:
        """``gate_stats`` as 0-dim tensors on the device (no host read)."""
        return self.mlp.gate_stat_tensors(self.get_latent(obs))


class TrackingMLPModel(MLPModel):
    """rsl-rl's ``MLPModel`` with the robust observation normaliser (the ``kind="mlp"`` ablation)."""

    def __init__(self, *args, obs_clip: float | None = DEFAULT_CLIP, obs_std_floor: float = DEFAULT_STD_FLOOR,
                 **kwargs) -> None:  # fmt: skip
        super().__init__(*args, **kwargs)
        make_robust(self, obs_clip, obs_std_floor)
