import copy
import math
from dataclasses import replace

import pytest
import torch

from fast_warp.training.ppo import (
    FastPPO,
    FastRunner,
    ModelConfig,
    TrainConfig,
    build_train_cfg,
    train_preset,
)

from . import ToyEnv, ToyEnvConfig, one_torch_thread  # noqa: F401 (autouse fixture)

TINY = ModelConfig(num_experts=3, hidden_dims=(16, 8))


def _alg(env: ToyEnv, **changes) -> FastPPO:
    cfg = build_train_cfg(replace(TrainConfig(actor=TINY, critic=TINY), **changes))
    cfg["multi_gpu"] = None
    return FastPPO.construct_algorithm(env.get_observations(), env, cfg, "cpu")


def _rollout(alg: FastPPO, env: ToyEnv, steps: int) -> tuple[list, object]:
    obs, raw = env.get_observations(), []
    with torch.inference_mode():
        for _ in range(steps):
            values = alg.critic(obs).clone()
            obs, r, d, ex = env.step(alg.act(obs))
            raw.append((r.clone(), values, ex["time_outs"].clone()))
            alg.process_env_step(obs, r, d, ex)
    return raw, obs


def test_train_cfg_has_paper_defaults():
    cfg = build_train_cfg(TrainConfig())
    a = cfg["algorithm"]
    assert cfg["num_steps_per_env"] == 24
    assert (a["num_learning_epochs"], a["num_mini_batches"], a["gamma"], a["lam"]) == (5, 4, 0.99, 0.95)
    assert (a["clip_param"], a["value_loss_coef"], a["entropy_coef"], a["max_grad_norm"]) == (
        0.2,
        1.0,
        0.01,
        1.0,
    )
    assert (a["learning_rate"], a["schedule"], a["desired_kl"], a["min_lr"], a["max_lr"]) == (
        1e-3, "adaptive", 0.01, 1e-5, 1e-2,
    )  # fmt: skip
    for m in ("actor", "critic"):
        assert cfg[m]["class_name"] == "fast_warp.training.moe:MoEModel"
        assert (cfg[m]["num_experts"], cfg[m]["hidden_dims"]) == (12, [512, 256, 128])
    assert cfg["obs_groups"] == {"actor": ["policy"], "critic": ["critic"]}
    cpu = train_preset("cpu")
    assert cpu.actor.num_experts < 12 and cpu.max_iterations <= 100
    with pytest.raises(ValueError):
        train_preset("tpu")


def test_learning_rate_is_clamped_to_configured_bounds():
    alg = _alg(ToyEnv(ToyEnvConfig(num_worlds=4)), min_lr=1e-4, max_lr=5e-3)
    alg.learning_rate = 1e-6
    assert alg.learning_rate == 1e-4
    alg.learning_rate = 1.0
    assert alg.learning_rate == 5e-3


def test_gae_and_timeout_bootstrap_match_hand_computation():
    env = ToyEnv(ToyEnvConfig(num_worlds=4, episode_length=2))
    alg = _alg(env, num_steps_per_env=3)
    raw, obs = _rollout(alg, env, 3)
    st, g, lam = alg.storage, alg.gamma, alg.lam
    for t, (r, v, to) in enumerate(raw):  # stored reward = r + gamma * V(s_t) on time-outs
        torch.testing.assert_close(st.rewards[t, :, 0], r + g * v[:, 0] * to.float())
    assert raw[1][2].any()  # time-outs (not failures) at step 2
    with torch.inference_mode():
        alg.compute_returns(obs)
        last = alg.critic(obs)[:, 0]
    rew, val, done = st.rewards[..., 0], st.values[..., 0], st.dones[..., 0].float()
    adv, ret = torch.zeros(4), torch.zeros(3, 4)
    for t in reversed(range(3)):
        nxt = last if t == 2 else val[t + 1]
        delta = rew[t] + (1 - done[t]) * g * nxt - val[t]
        adv = delta + (1 - done[t]) * g * lam * adv
        ret[t] = adv + val[t]
    torch.testing.assert_close(st.returns[..., 0], ret)
    a = ret - val
    torch.testing.assert_close(st.advantages[..., 0], (a - a.mean()) / (a.std() + 1e-8))


def test_ppo_losses_match_hand_computation():
    torch.manual_seed(0)
    env = ToyEnv(ToyEnvConfig(num_worlds=8))
    alg = _alg(env, num_steps_per_env=4, num_learning_epochs=1, num_mini_batches=1, schedule="fixed")
    _, obs = _rollout(alg, env, 4)
    st = alg.storage
    st.actions_log_prob += 0.5 * torch.randn_like(st.actions_log_prob)  # ratios on both sides of the clip
    st.values += 0.5 * torch.randn_like(st.values)
    with torch.inference_mode():
        alg.compute_returns(obs)
    actor, critic = copy.deepcopy(alg.actor), copy.deepcopy(alg.critic)
    flat = st.observations.flatten(0, 1)
    losses = alg.update()
    with torch.no_grad():
        actor(flat, stochastic_output=True)
        logp = actor.get_output_log_prob(st.actions.flatten(0, 1))
        ratio = torch.exp(logp - st.actions_log_prob.flatten()).double()
        adv = st.advantages.flatten().double()
        assert (ratio > 1.2).any() and (ratio < 0.8).any()
        surrogate = torch.maximum(-adv * ratio, -adv * ratio.clamp(0.8, 1.2)).mean()
        v, v_old, ret = (
            critic(flat).double(),
            st.values.flatten(0, 1).double(),
            st.returns.flatten(0, 1).double(),
        )
        v_clip = v_old + (v - v_old).clamp(-0.2, 0.2)
        value = torch.maximum((v - ret) ** 2, (v_clip - ret) ** 2).mean()
        std = actor.output_std[0].double()
        entropy = (0.5 + 0.5 * math.log(2 * math.pi) + std.log()).sum()
    assert losses["surrogate"] == pytest.approx(surrogate.item(), rel=1e-4, abs=1e-6)
    assert losses["value"] == pytest.approx(value.item(), rel=1e-4, abs=1e-6)
    assert losses["entropy"] == pytest.approx(entropy.item(), rel=1e-5)
    assert alg.last_stats["kl"] > 0 and "actor_gate_entropy" in alg.last_stats


def test_storage_keeps_s_t_when_env_refreshes_obs_in_place():
    env = ToyEnv(ToyEnvConfig(num_worlds=4, in_place_obs=True))
    alg = _alg(env, num_steps_per_env=3)
    seen, obs = [], env.get_observations()
    with torch.inference_mode():
        for _ in range(3):
            seen.append(obs["policy"].clone())
            obs, r, d, ex = env.step(alg.act(obs))
            alg.process_env_step(obs, r, d, ex)
    torch.testing.assert_close(alg.storage.observations["policy"], torch.stack(seen))


def test_bf16_update_runs_and_is_finite():
    env = ToyEnv(ToyEnvConfig(num_worlds=8))
    alg = _alg(env, num_steps_per_env=4, bf16=True)
    assert alg.use_mixed_precision
    _, obs = _rollout(alg, env, 4)
    with torch.inference_mode():
        alg.compute_returns(obs)
    assert all(math.isfinite(v) for v in alg.update().values())


def test_runner_learns_and_logs(tmp_path, capsys):
    torch.manual_seed(0)
    env = ToyEnv(ToyEnvConfig(num_worlds=32))
    tc = replace(train_preset("cpu"), actor=TINY, critic=TINY, save_interval=100)
    runner = FastRunner(env, build_train_cfg(tc), log_dir=str(tmp_path), obs_layouts=env.obs_layouts)
    runner.learn(25)
    hist = runner.logger.history
    assert len(hist) == 25
    first = sum(r["reward"] for r in hist[:3]) / 3
    last = sum(r["reward"] for r in hist[-3:]) / 3
    assert last > first + 1.0, (first, last)
    out = capsys.readouterr().out
    assert "training summary" in out and "mean reward" in out
    assert (tmp_path / "model_24.pt").is_file() and (tmp_path / "train_log.txt").stat().st_size > 0

    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    tags = set(EventAccumulator(str(tmp_path)).Reload().Tags()["scalars"])
    for tag in ("Episode_Reward/track", "Episode_Reward/action_rate", "Metrics/success_rate", "Policy/kl",
                "MoE/actor_gate_entropy", "Train/mean_reward", "Loss/learning_rate"):  # fmt: skip
        assert tag in tags, tag
