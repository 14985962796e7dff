"""Parseval regulariser: zero on √s-orthogonal matrices, the two Gram forms, gradients."""

from __future__ import annotations

import pytest
import torch
import torch.nn as nn

from fast_warp.training.parseval import (
    hidden_linears,
    init_parseval_mlp,
    parseval_error,
    parseval_grad,
    parseval_loss,
    parseval_penalty,
)

S = 2.0
SHAPES = [(64, 16), (16, 64), (32, 32)]  # tall, wide, square (torch layout: out, in)


def scaled_orthogonal(out: int, inp: int, scale: float, dtype=torch.float64) -> torch.Tensor:
    w = torch.empty(out, inp, dtype=dtype)
    nn.init.orthogonal_(w, gain=scale**0.5)
    return w


@pytest.mark.parametrize("shape", SHAPES)
def test_zero_on_scaled_orthogonal(shape):
    torch.manual_seed(0)
    w = scaled_orthogonal(*shape, S)
    assert parseval_loss(w, S).item() == pytest.approx(0.0, abs=1e-18)
    assert parseval_error(w, S) < 1e-12
    # not zero for the wrong scale, so the test can fail
    assert parseval_loss(w, 1.0).item() > 1.0


@pytest.mark.parametrize("shape", SHAPES)
def test_two_forms_differ_by_constant(shape):
    """‖WᵀW − sI‖² − ‖WWᵀ − sI‖² = s²(in − out) for any W: the long-side form is s²|in−out| on Parseval W."""
    torch.manual_seed(1)
    out, inp = shape
    w = torch.randn(out, inp, dtype=torch.float64)
    paper = (w.T @ w - S * torch.eye(inp, dtype=w.dtype)).pow(2).sum()  # ‖WᵀW − sI‖² (in × in)
    other = (w @ w.T - S * torch.eye(out, dtype=w.dtype)).pow(2).sum()
    assert (paper - other).item() == pytest.approx(S**2 * (inp - out), rel=1e-9, abs=1e-9)
    shorter = paper if inp <= out else other
    assert parseval_loss(w, S).item() == pytest.approx(shorter.item(), rel=1e-12)


@pytest.mark.parametrize("shape", SHAPES)
def test_gradient_matches_autograd_and_analytic(shape):
    torch.manual_seed(2)
    w = (0.3 * torch.randn(*shape, dtype=torch.float64)).requires_grad_(True)
    parseval_loss(w, S).backward()
    assert torch.allclose(w.grad, parseval_grad(w.detach(), S), rtol=1e-10, atol=1e-10)
    # and the long-side (paper) form has the same gradient
    w2 = w.detach().clone().requires_grad_(True)
    (w2.T @ w2 - S * torch.eye(shape[1], dtype=w2.dtype)).pow(2).sum().backward()
    assert torch.allclose(w2.grad, w.grad, rtol=1e-10, atol=1e-10)


def test_gradient_finite_difference():
    torch.manual_seed(3)
    w = 0.5 * torch.randn(6, 9, dtype=torch.float64)
    grad = parseval_grad(w, S)
    h = 1e-6
    for i, j in [(0, 0), (2, 5), (5, 8), (3, 1)]:
        e = torch.zeros_like(w)
        e[i, j] = h
        fd = (parseval_loss(w + e, S) - parseval_loss(w - e, S)) / (2 * h)
        assert fd.item() == pytest.approx(grad[i, j].item(), rel=1e-6, abs=1e-8)


def test_penalty_skips_last_layer_and_init():
    torch.manual_seed(4)
    mlp = nn.Sequential(nn.Linear(20, 64), nn.ELU(), nn.Linear(64, 32), nn.ELU(), nn.Linear(32, 8))
    layers = hidden_linears(mlp)
    assert layers == [mlp[0], mlp[2]]
    expected = parseval_loss(mlp[0].weight, S) + parseval_loss(mlp[2].weight, S)
    assert torch.allclose(parseval_penalty(mlp, S), expected)
    init_parseval_mlp(mlp, S)
    assert parseval_penalty(mlp, S).item() < 1e-9  # float32 round-off only
    assert torch.count_nonzero(mlp[4].weight) == 0 and torch.count_nonzero(mlp[4].bias) == 0
    # the last layer is never penalised, whatever it holds
    nn.init.normal_(mlp[4].weight, std=10.0)
    assert parseval_penalty(mlp, S).item() < 1e-9


def test_minimising_the_loss_reaches_parseval():
    """Gradient descent on the regulariser alone drives a random matrix to √s-scaled semi-orthogonality."""
    torch.manual_seed(5)
    w = (0.2 * torch.randn(48, 24, dtype=torch.float64)).requires_grad_(True)
    opt = torch.optim.Adam([w], lr=1e-2)
    for _ in range(400):
        opt.zero_grad()
        parseval_loss(w, S).backward()
        opt.step()
    assert parseval_error(w, S) < 1e-3
    sv = torch.linalg.svdvals(w.detach())
    assert torch.allclose(sv, torch.full_like(sv, S**0.5), atol=1e-3)


def test_penalty_reduction_float64_by_hand():
    """parseval_penalty = Σ over hidden layers (a sum, not a mean) of ‖WᵀW − sI‖²_F in the paper's form,
    less the constant s²·(in − out) of a wide layer (in > out); by hand, entry by entry, in float64."""
    torch.manual_seed(6)
    layers = [nn.Linear(10, 24), nn.ELU(), nn.Linear(24, 12), nn.ELU(), nn.Linear(12, 12), nn.ELU()]
    mlp = nn.Sequential(*layers, nn.Linear(12, 3)).double()  # tall, wide, square hidden layers
    total = 0.0
    for m in (mlp[0], mlp[2], mlp[4]):  # every linear layer but the last
        w = m.weight.detach().numpy()  # torch layout (out, in)
        out, inp = w.shape
        paper = sum(
            (sum(w[k, i] * w[k, j] for k in range(out)) - S * (i == j)) ** 2
            for i in range(inp)
            for j in range(inp)
        )  # ‖WᵀW − sI_in‖²_F entry by entry
        total += paper - (S**2 * (inp - out) if inp > out else 0.0)
    assert parseval_penalty(mlp, S).item() == pytest.approx(total, rel=1e-12)
