"""The action distribution samples what rsl-rl's does, without ``torch.normal``'s host-side std check."""

import pytest
import torch
from rsl_rl.modules.distribution import GaussianDistribution as RslGaussian

from fast_warp.training.config import train_preset
from fast_warp.training.distribution import GaussianDistribution
from fast_warp.training.ppo import build_train_cfg


def _pair(std: float = 0.7) -> tuple[RslGaussian, GaussianDistribution]:
    ours, theirs = GaussianDistribution(29, init_std=std), RslGaussian(29, init_std=std)
    with torch.no_grad():  # a std per action dimension, as after training
        ours.std_param.copy_(torch.linspace(0.05, 1.3, 29))
        theirs.std_param.copy_(ours.std_param)
    return theirs, ours


def test_samples_are_rsl_rls_bit_for_bit():
    theirs, ours = _pair()
    mean = torch.randn(513, 29)
    for dist in (theirs, ours):
        dist.update(mean)
    torch.manual_seed(11)
    expected = theirs.sample()
    torch.manual_seed(11)
    got = ours.sample()
    assert torch.equal(got, expected)
    assert torch.equal(ours.log_prob(got), theirs.log_prob(expected))
    assert torch.equal(ours.entropy, theirs.entropy)
    assert ours.state_dict().keys() == theirs.state_dict().keys()


def test_sample_statistics_follow_mean_and_std():
    _, ours = _pair()
    mean = torch.linspace(-2, 2, 29).expand(20000, 29)
    ours.update(mean)
    torch.manual_seed(0)
    x = ours.sample()
    assert x.shape == mean.shape
    torch.testing.assert_close(x.mean(0), mean[0], atol=0.03, rtol=0)
    torch.testing.assert_close(x.std(0), ours.std_param.detach(), atol=0.0, rtol=0.03)


def test_sampling_never_calls_torch_normal(monkeypatch):
    """``torch.normal(mean, std)`` is the call that checks std on the host (a CUDA sync per sample)."""
    theirs, ours = _pair()
    for dist in (theirs, ours):
        dist.update(torch.zeros(8, 29))

    def refuse(*args, **kwargs):
        raise AssertionError("torch.normal called")

    monkeypatch.setattr(torch, "normal", refuse)
    ours.sample()
    with pytest.raises(AssertionError, match="torch.normal called"):  # the check can fail: rsl-rl's does
        theirs.sample()


def test_sample_before_update_is_refused():
    with pytest.raises(RuntimeError, match="before update"):
        GaussianDistribution(29).sample()


def test_the_training_config_names_it():
    dist = build_train_cfg(train_preset("gpu"))["actor"]["distribution_cfg"]
    assert dist["class_name"] == "fast_warp.training.distribution:GaussianDistribution"
