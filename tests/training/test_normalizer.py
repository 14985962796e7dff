"""The robust observation normaliser: an input that never moved in training stays bounded."""

import torch
from rsl_rl.modules.normalization import EmpiricalNormalization

from fast_warp.training.normalizer import RobustNormalization


def test_frozen_input_is_bounded_and_matches_rsl_rl_elsewhere():
    torch.manual_seed(0)
    train = torch.randn(4096, 3) * torch.tensor([1.0, 0.5, 0.0])  # the last input never moves (a wrist)
    rsl, ours = EmpiricalNormalization(3), RobustNormalization(3, clip=10.0, std_floor=0.05)
    rsl.update(train)
    ours.update(train)
    real = torch.tensor([[0.3, -0.2, 0.5]])  # legal on the robot: the wrist at 0.5 rad
    assert rsl(real)[0, 2] > 45  # rsl-rl: 0.5 / (0 + 0.01) = 50 standard deviations
    z = ours(real)
    assert abs(float(z[0, 2]) - 0.5 / (0.05 + 0.01)) < 1e-4 and z.abs().max() <= 10.0
    torch.testing.assert_close(z[:, :2], rsl(real)[:, :2])  # moving inputs: unchanged
    assert ours(torch.tensor([[1e6, 0.0, 0.0]]))[0, 0] == 10.0  # clipped
    # same buffers: rsl-rl checkpoints load into it and back
    ours.load_state_dict(rsl.state_dict())
    EmpiricalNormalization(3).load_state_dict(ours.state_dict())


def test_models_use_it_and_export_it():
    from fast_warp.training.ppo import ModelConfig, TrainConfig, build_train_cfg

    from . import ToyEnv, ToyEnvConfig

    env = ToyEnv(ToyEnvConfig(num_worlds=4, obs_dim=5))
    for kind in ("moe", "mlp"):
        m = ModelConfig(kind=kind, num_experts=2, hidden_dims=(8,))
        cfg = build_train_cfg(TrainConfig(actor=m, critic=m))
        from fast_warp.training.ppo import FastRunner

        runner = FastRunner(env, cfg, log_dir=None)
        for model in (runner.alg.actor, runner.alg.critic):
            assert isinstance(model.obs_normalizer, RobustNormalization), kind
