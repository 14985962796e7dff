"""Residual policy on a frozen MoE base: zero start, frozen base, std/KL, Prop. 2 on the model, export."""

from __future__ import annotations

import numpy as np
import onnxruntime as ort
import pytest
import torch
from rsl_rl.modules.distribution import GaussianDistribution
from tensordict import TensorDict

from fast_warp.training.checkpoint import save_checkpoint
from fast_warp.training.config import OBS_GROUPS as GROUPS
from fast_warp.training.onnx_export import export_policy_onnx
from fast_warp.training.parseval import parseval_penalty
from fast_warp.training.residual import ResidualModel, gaussian_kl
from fast_warp.training.safe_classes import UnknownClassError

N, D_POLICY, D_CRITIC, A = 64, 40, 52, 29
BASE_CFG = {
    "class_name": "fast_warp.training.moe:MoEModel",
    "hidden_dims": [32, 16],
    "num_experts": 3,
    "obs_normalization": True,
    "distribution_cfg": {"class_name": "rsl_rl.modules.distribution:GaussianDistribution", "init_std": 1.0},
}


def make_obs(n: int = N, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            "policy": 3.0 + 2.0 * torch.randn(n, D_POLICY, generator=g),
            "critic": torch.randn(n, D_CRITIC, generator=g),
        },
        batch_size=[n],
    )


def pretrained_base_checkpoint(path) -> str:
    """A base actor with non-trivial weights, normaliser statistics and a per-joint learned std."""
    from fast_warp.training.moe import MoEModel

    torch.manual_seed(0)
    obs = make_obs(512)
    kwargs = {k: v for k, v in BASE_CFG.items() if k != "class_name"}
    base = MoEModel(obs, GROUPS, "actor", A, **kwargs)
    base.update_normalization(obs)  # running mean/std away from (0, 1)
    with torch.no_grad():
        base.distribution.std_param.copy_(torch.linspace(0.2, 0.9, A))
    state = {"actor_state_dict": base.state_dict(), "critic_state_dict": {}, "optimizer_state_dict": {}}
    save_checkpoint(
        path, state, config={}, obs_layouts=None, obs_dims={"actor": D_POLICY, "critic": D_CRITIC}
    )
    return str(path)


@pytest.fixture(scope="module")
def base_ckpt(tmp_path_factory) -> str:
    return pretrained_base_checkpoint(tmp_path_factory.mktemp("base") / "base.pt")


def make_residual(base_ckpt: str, hidden=(64, 32, 16), **kwargs) -> ResidualModel:
    torch.manual_seed(1)
    return ResidualModel(make_obs(), GROUPS, "actor", A, BASE_CFG, base_ckpt, hidden_dims=hidden, **kwargs)


def test_zero_init_equals_base_and_kl_zero(base_ckpt):
    model = make_residual(base_ckpt)
    obs = make_obs(seed=3)
    with torch.no_grad():
        assert torch.equal(model(obs), model.base(obs))  # deterministic actions: bit-identical
        model(obs, stochastic_output=True)
        assert torch.equal(model.output_std, model.base_std().expand(N, A))
        assert torch.equal(model.output_std[0], torch.linspace(0.2, 0.9, A))  # the base's learned std
        assert torch.equal(model.kl_to_base(), torch.zeros(N))
    assert parseval_penalty(model.mlp, 2.0).item() < 1e-8  # √s-orthogonal hidden layers
    # default std_mode "base": the residual's std is a frozen copy of the base's (Proposition 2's shared Σ)
    assert model.std_mode == "base" and not model.distribution.std_param.requires_grad
    assert model.distribution.std_param is not model.base.distribution.std_param
    assert not any(p.requires_grad for p in model.base.parameters())
    for mode in ("shared", "learned"):  # one learnable std, starting at the base's
        other = make_residual(base_ckpt, std_mode=mode)
        assert other.distribution.std_param.requires_grad
        assert torch.equal(other.distribution.std_param, model.distribution.std_param)
    with pytest.raises(ValueError, match="std_mode"):
        make_residual(base_ckpt, std_mode="bogus")
    with pytest.raises(ValueError, match="init"):
        make_residual(base_ckpt, init="bogus")


def test_standard_init_is_pytorch_default_with_zero_last_layer(base_ckpt):
    """init "standard": hidden layers exactly as PyTorch's default Linear init draws them, last layer zero."""
    from rsl_rl.modules import MLP

    model = make_residual(base_ckpt, init="standard")
    torch.manual_seed(1)  # make_residual's seed: the residual MLP is the first thing drawn
    ref = MLP(D_POLICY, A, [64, 32, 16], "elu")
    linears = [m for m in model.mlp.modules() if isinstance(m, torch.nn.Linear)]
    ref_linears = [m for m in ref.modules() if isinstance(m, torch.nn.Linear)]
    for m, r in zip(linears[:-1], ref_linears[:-1], strict=True):
        assert torch.equal(m.weight, r.weight) and torch.equal(m.bias, r.bias)
    assert torch.count_nonzero(linears[-1].weight) == 0 and torch.count_nonzero(linears[-1].bias) == 0
    assert parseval_penalty(model.mlp, 2.0).item() > 1.0  # not at the Parseval optimum
    obs = make_obs(seed=3)
    with torch.no_grad():
        assert torch.equal(model(obs), model.base(obs))  # π = π_b at start whatever the init


def test_base_stays_eval_and_normaliser_frozen(base_ckpt):
    model = make_residual(base_ckpt)
    model.train()
    assert model.training and model.mlp.training and not model.base.training
    before = {k: v.clone() for k, v in model.base.state_dict().items()}
    model.update_normalization(make_obs(seed=5))
    model.base.obs_normalizer.update(make_obs(seed=6)["policy"])  # even a direct call is a no-op in eval
    for k, v in model.base.state_dict().items():
        assert torch.equal(v, before[k]), k


def test_residual_reads_base_normalised_input(base_ckpt):
    model = make_residual(base_ckpt)
    obs = make_obs(seed=7)
    with torch.no_grad():
        model.mlp[-1].weight.normal_()  # non-zero residual
        expected = model.base(obs) + model.mlp(model.base.obs_normalizer(obs["policy"]))
        assert torch.allclose(model(obs), expected, atol=1e-6)
        assert torch.allclose(model.residual_mean, model(obs) - model.base_mean, atol=1e-6)


def test_gaussian_kl_closed_form():
    torch.manual_seed(2)
    mu, mu_b = torch.randn(100, 7, dtype=torch.float64), torch.randn(100, 7, dtype=torch.float64)
    std, std_b = torch.rand(100, 7, dtype=torch.float64) + 0.1, torch.rand(100, 7, dtype=torch.float64) + 0.1
    ref = torch.distributions.kl_divergence(
        torch.distributions.Normal(mu, std), torch.distributions.Normal(mu_b, std_b)
    )
    assert torch.allclose(gaussian_kl(mu, std, mu_b, std_b), ref.sum(-1), rtol=1e-12)
    # direction matters: this is KL(π ‖ π_b), not KL(π_b ‖ π)
    assert not torch.allclose(gaussian_kl(mu, std, mu_b, std_b), gaussian_kl(mu_b, std_b, mu, std))


def test_kl_to_base_with_drifted_std_and_residual(base_ckpt):
    model = make_residual(base_ckpt, std_mode="learned")
    obs = make_obs(seed=8)
    with torch.no_grad():
        model.mlp[-1].bias.normal_(0.0, 0.1)
        model.distribution.std_param.mul_(1.3)
        model(obs, stochastic_output=True)
        std_b = torch.linspace(0.2, 0.9, A).expand(N, A)
        dist = torch.distributions.Normal
        ref = torch.distributions.kl_divergence(
            dist(model.output_mean, model.output_std), dist(model.base_mean, std_b)
        )
        assert torch.allclose(model.kl_to_base(), ref.sum(-1), rtol=1e-5)
        assert isinstance(model.distribution, GaussianDistribution)


def test_kl_reduction_float64_by_hand(base_ckpt):
    """kl_to_base per sample = Σ over action dims of the closed form, checked in float64 with numpy, for
    each std_mode ("shared": π_b gets π's Σ, so the KL is ½ Σ_i μ_r,i²/σ_i²)."""
    obs = make_obs(seed=12)
    for mode in ("base", "shared", "learned"):
        model = make_residual(base_ckpt, std_mode=mode)
        with torch.no_grad():
            model.mlp[-1].bias.normal_(0.0, 0.2)
            if mode != "base":
                model.distribution.std_param.mul_(1.25)
            model(obs, stochastic_output=True)
            kl = model.kl_to_base().double().numpy()
        mu = model.output_mean.detach().double().numpy()
        mu_b = model.base_mean.double().numpy()
        sig = model.output_std.detach().double().numpy()
        sig_b = sig if mode == "shared" else np.broadcast_to(np.linspace(0.2, 0.9, A), sig.shape)
        ref = np.zeros(N)
        for n in range(N):
            for i in range(A):
                var, var_b, d2 = sig[n, i] ** 2, sig_b[n, i] ** 2, (mu[n, i] - mu_b[n, i]) ** 2
                ref[n] += np.log(sig_b[n, i] / sig[n, i]) + (var + d2) / (2 * var_b) - 0.5
        np.testing.assert_allclose(kl, ref, rtol=2e-5)
        if mode == "shared":
            np.testing.assert_allclose(kl, 0.5 * ((mu - mu_b) ** 2 / sig**2).sum(-1), rtol=2e-5)
        if mode == "learned":  # the std drift adds to the KL
            assert (kl > 0.5 * ((mu - mu_b) ** 2 / sig_b**2).sum(-1)).all()


def test_proposition2_on_model(base_ckpt):
    """Shared Σ (std not drifted) ⇒ ‖μ_r(s)‖ ≤ √(2 ε λ_max(Σ)) with ε = max_s KL(π(·|s) ‖ π_b(·|s))."""
    model = make_residual(base_ckpt)
    obs = make_obs(n=1000, seed=9)
    with torch.no_grad():
        model.mlp[-1].weight.normal_(0.0, 0.05)
        model(obs, stochastic_output=True)
        eps = model.kl_to_base().max()
        lam_max = model.base_std().square().max()
        assert eps > 0
        assert (model.residual_mean.norm(dim=-1) <= torch.sqrt(2 * eps * lam_max) * (1 + 1e-5)).all()


@pytest.mark.parametrize("kind", ["onnx", "jit"])
def test_export_base_plus_residual(base_ckpt, tmp_path, kind):
    model = make_residual(base_ckpt).eval()
    with torch.no_grad():
        model.mlp[-1].weight.normal_(0.0, 0.1)  # so the residual visibly contributes
    obs = make_obs(seed=10)
    with torch.no_grad():
        ref = model(obs).numpy()
        assert np.abs(ref - model.base(obs).numpy()).max() > 1e-2
    x = obs["policy"].numpy()
    if kind == "onnx":
        path = export_policy_onnx(model, tmp_path / "adapted.onnx")
        sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        (got,) = sess.run(["actions"], {"obs": x})
    else:
        scripted = torch.jit.script(model.as_jit())
        got = scripted(torch.from_numpy(x)).detach().numpy()
    assert np.abs(got - ref).max() < 1e-4


def test_rejects_state_dependent_std(base_ckpt):
    # Not one of the project's distributions: the class allow-list refuses it before the type check.
    cfg = dict(BASE_CFG, distribution_cfg={"class_name": "HeteroscedasticGaussianDistribution"})
    with pytest.raises(UnknownClassError, match="HeteroscedasticGaussianDistribution"):
        ResidualModel(make_obs(), GROUPS, "actor", A, cfg, None, hidden_dims=(16, 16, 16))


def test_adapted_checkpoint_roundtrip_without_base_file(base_ckpt):
    """A saved adapted actor holds the base too: a fresh model with base_checkpoint=None restores it all."""
    model = make_residual(base_ckpt)
    with torch.no_grad():
        model.mlp[-1].weight.normal_()
    fresh = ResidualModel(make_obs(), GROUPS, "actor", A, BASE_CFG, None, hidden_dims=(64, 32, 16))
    fresh.load_state_dict(model.state_dict())
    obs = make_obs(seed=11)
    with torch.no_grad():
        assert torch.equal(fresh(obs), model(obs))
