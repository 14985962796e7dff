"""The paper's two propositions, checked numerically on the residual MLP used for adaptation.

Prop. 1: ‖W_lᵀW_l − sI‖₂ ≤ ε_l (l < L) and 1-Lipschitz φ ⇒ Lip(π_r) ≤ ∏_l √(s + ε_l) · ‖W_L‖₂.
Prop. 2: π = N(μ_b + μ_r, Σ), π_b = N(μ_b, Σ), KL(π‖π_b) ≤ ε ⇒ ‖μ_r‖₂ ≤ √(2ε λ_max(Σ)).
"""

from __future__ import annotations

import math

import torch
import torch.nn as nn
from rsl_rl.modules import MLP

from fast_warp.training.parseval import hidden_linears, init_parseval_mlp, parseval_error
from fast_warp.training.residual import gaussian_kl

S = 2.0
D_IN, D_OUT = 48, 12


def residual_mlp(noise: float, seed: int) -> MLP:
    """The residual architecture ([512, 256, 128], ELU), Parseval-initialised then perturbed by ``noise``."""
    torch.manual_seed(seed)
    mlp = MLP(D_IN, D_OUT, [512, 256, 128], "elu").double()
    init_parseval_mlp(mlp, S)
    with torch.no_grad():
        for m in mlp.modules():
            if isinstance(m, nn.Linear):
                m.weight.add_(noise * torch.randn_like(m.weight) / math.sqrt(m.weight.shape[1]))
                m.bias.normal_(0.0, 0.1)
        nn.init.normal_(mlp[-1].weight, std=0.3)  # a trained, non-zero output layer
    return mlp


def empirical_lipschitz(mlp: nn.Module, n: int = 2000) -> float:
    """max ‖f(x) − f(y)‖/‖x − y‖ over far and near random pairs, and Jacobian norms (all lower bounds)."""
    torch.manual_seed(123)
    x = 2.0 * torch.randn(n, D_IN, dtype=torch.float64)
    y_far = 2.0 * torch.randn(n, D_IN, dtype=torch.float64)
    y_near = x + 1e-3 * torch.randn(n, D_IN, dtype=torch.float64)
    with torch.no_grad():
        fx = mlp(x)
        ratios = [((fx - mlp(y)).norm(dim=1) / (x - y).norm(dim=1)).max().item() for y in (y_far, y_near)]
    jac_norms = [
        torch.linalg.matrix_norm(torch.autograd.functional.jacobian(mlp, x[i]), ord=2).item()
        for i in range(20)
    ]
    return max(ratios + jac_norms)


def test_elu_is_one_lipschitz():
    x = torch.linspace(-20, 20, 100001, dtype=torch.float64)
    slope = torch.diff(nn.functional.elu(x)) / torch.diff(x)
    assert slope.max().item() <= 1.0 + 1e-12


def test_proposition1_lipschitz_bound():
    for noise, seed in [(0.0, 0), (0.05, 1), (0.3, 2)]:
        mlp = residual_mlp(noise, seed)
        linears = [m for m in mlp.modules() if isinstance(m, nn.Linear)]
        eps = [parseval_error(m.weight, S) for m in hidden_linears(mlp)]
        w_last = torch.linalg.matrix_norm(linears[-1].weight.detach(), ord=2).item()
        bound = math.prod(math.sqrt(S + e) for e in eps) * w_last
        spectral_product = math.prod(
            torch.linalg.matrix_norm(m.weight.detach(), ord=2).item() for m in linears
        )
        lip = empirical_lipschitz(mlp)
        assert lip <= spectral_product * (1 + 1e-9), (noise, lip, spectral_product)
        assert spectral_product <= bound * (1 + 1e-9), (noise, spectral_product, bound)
        if noise > 0:
            # ε matters: assuming exact Parseval (ε = 0) would understate the spectral product
            assert spectral_product > S ** (len(eps) / 2) * w_last


def test_proposition2_kl_bounds_residual_mean():
    torch.manual_seed(7)
    n, m = 4096, 29
    std = torch.exp(torch.empty(m, dtype=torch.float64).uniform_(-2.0, 0.0))  # shared diagonal Σ
    mu_b = torch.randn(n, m, dtype=torch.float64)
    mu_r = 0.05 * torch.randn(n, m, dtype=torch.float64) * torch.rand(n, 1, dtype=torch.float64)
    kl = gaussian_kl(mu_b + mu_r, std.expand(n, m), mu_b, std.expand(n, m))
    # equal covariances: KL = ½ μ_rᵀ Σ⁻¹ μ_r
    assert torch.allclose(kl, 0.5 * (mu_r.square() / std.square()).sum(-1), rtol=1e-12)
    eps = kl.max()
    lam_max = std.square().max()
    assert (mu_r.norm(dim=-1) <= torch.sqrt(2 * eps * lam_max) * (1 + 1e-12)).all()
    # pointwise (ε = KL(s)) too, with equality along the largest-variance axis
    assert (mu_r.norm(dim=-1) <= torch.sqrt(2 * kl * lam_max) * (1 + 1e-12)).all()
    e = torch.zeros(m, dtype=torch.float64)
    e[std.argmax()] = 0.1
    kl_e = gaussian_kl(e, std, torch.zeros(m, dtype=torch.float64), std)
    assert torch.isclose(e.norm(), torch.sqrt(2 * kl_e * lam_max), rtol=1e-12)


def test_proposition2_full_covariance():
    """The proposition is stated for any shared Σ, not only diagonal ones."""
    torch.manual_seed(8)
    m = 6
    a = torch.randn(m, m, dtype=torch.float64)
    cov = a @ a.T + 0.1 * torch.eye(m, dtype=torch.float64)
    mu_b = torch.randn(500, m, dtype=torch.float64)
    mu_r = 0.2 * torch.randn(500, m, dtype=torch.float64)
    mvn = torch.distributions.MultivariateNormal
    kl = torch.distributions.kl_divergence(mvn(mu_b + mu_r, cov), mvn(mu_b, cov))
    lam_max = torch.linalg.eigvalsh(cov).max()
    assert (mu_r.norm(dim=-1) <= torch.sqrt(2 * kl * lam_max) * (1 + 1e-10)).all()
    assert (mu_r.norm(dim=-1) <= torch.sqrt(2 * kl.max() * lam_max)).all()
