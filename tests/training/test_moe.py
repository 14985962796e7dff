import math

import pytest
import torch
from tensordict import TensorDict

from fast_warp.training.moe import MixtureOfExperts, MoEModel

GAUSS = {"class_name": "rsl_rl.modules.distribution:GaussianDistribution", "init_std": 0.7}


def _obs(n: int = 6) -> TensorDict:
    g = torch.Generator().manual_seed(0)
    return TensorDict(
        {"policy": torch.randn(n, 10, generator=g), "critic": torch.randn(n, 14, generator=g)}, [n]
    )


def _reference(moe: MixtureOfExperts, x: torch.Tensor) -> torch.Tensor:
    """Each expert evaluated on its own with a Python loop, then the explicit weighted sum."""
    layers = [moe.first, *moe.hidden, moe.head]
    gate = torch.softmax(moe.gate[2](torch.nn.functional.elu(moe.gate[0](x))), dim=-1)
    out = 0
    for e in range(moe.num_experts):
        h = x
        for i, layer in enumerate(layers):
            h = h @ layer.weight[e] + layer.bias[e, 0]
            if i < len(layers) - 1:
                h = torch.nn.functional.elu(h)
        out = out + gate[:, e : e + 1] * h
    return out


def test_output_equals_weighted_sum_of_experts():
    torch.manual_seed(0)
    moe = MixtureOfExperts(10, 3, (16, 8, 4), num_experts=5).double()
    x = torch.randn(7, 10, dtype=torch.float64)
    torch.testing.assert_close(moe(x), _reference(moe, x), rtol=1e-12, atol=1e-12)


def test_gate_weights_are_a_distribution_and_gate_size_is_half_input():
    moe = MixtureOfExperts(10, 3, (16,), num_experts=4)
    g = moe.gate_weights(torch.randn(9, 10) * 5)
    assert g.shape == (9, 4) and (g > 0).all()
    torch.testing.assert_close(g.sum(-1), torch.ones(9))
    assert moe.gate[0].out_features == 5
    stats = moe.gate_stats(torch.randn(9, 10))
    assert 0.0 < stats["gate_entropy"] <= math.log(4) + 1e-6
    assert sum(stats[f"expert_load_{e}"] for e in range(4)) == pytest.approx(1.0, abs=1e-5)


def test_gradients_reach_every_expert_and_the_gate():
    torch.manual_seed(1)
    moe = MixtureOfExperts(10, 3, (16, 8), num_experts=4)
    moe(torch.randn(32, 10)).square().sum().backward()
    for name, p in moe.named_parameters():
        assert p.grad is not None, name
        if p.dim() == 3:  # (E, in, out): every expert slice gets gradient
            assert (p.grad.flatten(1).abs().sum(1) > 0).all(), name
        else:
            assert p.grad.abs().sum() > 0, name


def test_init_matches_nn_linear_per_expert():
    moe = MixtureOfExperts(400, 3, (512,), num_experts=3)
    bound = 1 / math.sqrt(400)
    w = moe.first.weight
    assert w.abs().max() <= bound and w.abs().max() > 0.95 * bound
    # experts are independent draws, not copies
    assert not torch.allclose(w[0], w[1])
    assert w.std().item() == pytest.approx(bound / math.sqrt(3), rel=0.05)


def test_moe_model_keeps_rsl_rl_machinery():
    obs = _obs()
    groups = {"actor": ["policy"], "critic": ["critic"]}
    actor = MoEModel(obs, groups, "actor", 4, hidden_dims=[16, 8], num_experts=3, obs_normalization=True,
                     distribution_cfg=GAUSS)  # fmt: skip
    critic = MoEModel(obs, groups, "critic", 1, hidden_dims=[16, 8], num_experts=3)
    assert isinstance(actor.mlp, MixtureOfExperts) and actor.obs_dim == 10 and critic.obs_dim == 14
    assert critic(obs).shape == (6, 1)
    actor.update_normalization(obs)
    a = actor(obs, stochastic_output=True)
    mean = actor.mlp(actor.obs_normalizer(obs["policy"]))
    torch.testing.assert_close(actor.output_mean, mean)
    torch.testing.assert_close(actor.output_std, torch.full((6, 4), 0.7))  # state-independent std
    ref = torch.distributions.Normal(mean, 0.7)
    torch.testing.assert_close(actor.get_output_log_prob(a), ref.log_prob(a).sum(-1))
    torch.testing.assert_close(actor.output_entropy, ref.entropy().sum(-1))
    torch.testing.assert_close(actor(obs), mean)  # deterministic by default
    jit = torch.jit.script(actor.as_jit())
    torch.testing.assert_close(jit(obs["policy"]), mean)
    assert set(actor.gate_stats(obs)) >= {"gate_entropy", "expert_load_max"}
