"""Parseval regularisation (Chung et al. 2024) for the residual policy's hidden layers.

The paper writes L(W) = ‖WᵀW − sI‖²_F. For a torch weight W of shape (out, in) the two Gram matrices
WᵀW (in × in) and WWᵀ (out × out) share their non-zero eigenvalues, so

    ‖WᵀW − sI_in‖²_F − ‖WWᵀ − sI_out‖²_F = s² · (in − out)     (a constant)

and both forms have the same gradient 4·W(WᵀW − sI) = 4·(WWᵀ − sI)W. We use the Gram of the *shorter*
side: it is exactly 0 for √s-scaled (semi-)orthogonal W, wide or tall, and its spectral-norm error
‖G − sI‖₂ is what Proposition 1 needs (λ_max(G) = ‖W‖₂² for either Gram).
"""

from __future__ import annotations

import torch
import torch.nn as nn


def gram_short(weight: torch.Tensor) -> torch.Tensor:
    """Gram matrix of the shorter side of a (out, in) weight: WWᵀ if out ≤ in else WᵀW."""
    return weight @ weight.T if weight.shape[0] <= weight.shape[1] else weight.T @ weight


def parseval_loss(weight: torch.Tensor, scale: float) -> torch.Tensor:
    """‖G − sI‖²_F with G the shorter-side Gram of ``weight``."""
    gram = gram_short(weight)
    eye = torch.eye(gram.shape[0], device=weight.device, dtype=weight.dtype)
    return (gram - scale * eye).pow(2).sum()


def parseval_grad(weight: torch.Tensor, scale: float) -> torch.Tensor:
    """Analytic gradient of :func:`parseval_loss`: 4·W(WᵀW − sI) (the same for both Gram forms)."""
    eye = torch.eye(weight.shape[1], device=weight.device, dtype=weight.dtype)
    return 4.0 * weight @ (weight.T @ weight - scale * eye)


def parseval_error(weight: torch.Tensor, scale: float) -> float:
    """Spectral-norm error ε = ‖G − sI‖₂ of Proposition 1 (shorter-side Gram)."""
    gram = gram_short(weight.detach())
    eye = torch.eye(gram.shape[0], device=weight.device, dtype=weight.dtype)
    return torch.linalg.matrix_norm(gram - scale * eye, ord=2).item()


def hidden_linears(mlp: nn.Module) -> list[nn.Linear]:
    """All linear layers of ``mlp`` except the last (the output layer is not regularised)."""
    return [m for m in mlp.modules() if isinstance(m, nn.Linear)][:-1]


def parseval_penalty(mlp: nn.Module, scale: float) -> torch.Tensor:
    """Σ_l ‖G_l − sI‖²_F over the hidden layers of ``mlp``: a *sum* over layers of the squared Frobenius
    norm (a sum over matrix entries), not a mean; unweighted (multiply by λ_p)."""
    return torch.stack([parseval_loss(m.weight, scale) for m in hidden_linears(mlp)]).sum()


def zero_last_layer(mlp: nn.Module) -> None:
    """Zero weight and bias of the last linear layer of ``mlp`` (its output is then 0 for any input)."""
    last = [m for m in mlp.modules() if isinstance(m, nn.Linear)][-1]
    nn.init.zeros_(last.weight)
    nn.init.zeros_(last.bias)


def init_parseval_mlp(mlp: nn.Module, scale: float) -> None:
    """Orthogonal hidden layers with gain √s (Parseval loss 0 at start), zero last layer, zero biases.

    The zero last layer makes the residual output 0, so the adapted policy equals the base at start.
    """
    linears = [m for m in mlp.modules() if isinstance(m, nn.Linear)]
    for m in linears[:-1]:
        nn.init.orthogonal_(m.weight, gain=scale**0.5)
        nn.init.zeros_(m.bias)
    zero_last_layer(mlp)
