"""FastPPO's sync-free update is rsl-rl 5.5.1's ``PPO.update`` (same parameters, losses and learning rate
from the same seed and storage) with a single device read, and ``sync_free_update`` selects it."""

import contextlib
import io
from dataclasses import replace

import pytest
import torch
from rsl_rl.algorithms import PPO

from fast_warp.training.ppo import FastPPO, ModelConfig, TrainConfig, build_train_cfg

from . import (  # noqa: F401 (one_torch_thread: autouse fixture)
    SyncOpTrace,
    ToyEnv,
    ToyEnvConfig,
    algorithm_state,
    collect_rollout,
    one_torch_thread,
    spy_reads,
)

# Loss means and stats: rsl-rl sums per-minibatch floats on the host, FastPPO float32 on the device, so
# their last bits depend on summation order and the CPU's SIMD (seen: 2.6e-6 relative on an AMD EPYC).
LOSS_RTOL = 1e-5

TINY = ModelConfig(num_experts=3, hidden_dims=(16, 8))
# 2 epochs x 2 minibatches of 16 samples (8 worlds x 4 steps)
BASE = TrainConfig(actor=TINY, critic=TINY, num_steps_per_env=4, num_learning_epochs=2, num_mini_batches=2)


def _filled(
    sync_free: bool, changes: dict, algorithm: dict | None = None, multi_gpu: dict | None = None
) -> FastPPO:
    """An algorithm built from seed 0 whose storage holds one rollout of the toy env (returns computed)."""
    torch.manual_seed(0)
    env = ToyEnv(ToyEnvConfig(num_worlds=8))
    cfg = build_train_cfg(replace(BASE, sync_free_update=sync_free, **changes))
    cfg["algorithm"].update(algorithm or {})
    cfg["multi_gpu"] = multi_gpu
    with contextlib.redirect_stdout(io.StringIO()):
        alg = FastPPO.construct_algorithm(env.get_observations(), env, cfg, "cpu")
    collect_rollout(alg, env, BASE.num_steps_per_env)
    return alg


CASES = {  # name: (TrainConfig changes, extra rsl-rl algorithm kwargs, expected LR after the update)
    # KL always < desired_kl / 2: x1.5 on each minibatch after the first (whose KL is exactly 0)
    "raises": (dict(desired_kl=10.0), {}, 1e-3 * 1.5**3),
    # KL > 2 desired_kl from the second minibatch on: / 1.5 three times
    "lowers": (dict(desired_kl=1e-6), {}, 1e-3 / 1.5**3),
    "raises_to_max_lr": (dict(desired_kl=10.0, max_lr=2e-3), {}, 2e-3),
    "lowers_to_min_lr": (dict(desired_kl=1e-6, min_lr=5e-4), {}, 5e-4),
    "fixed_schedule": (dict(schedule="fixed"), {}, 1e-3),
    "bf16_unclipped_value_loss": (dict(bf16=True, use_clipped_value_loss=False, desired_kl=1e-6), {}, None),
    "advantages_per_minibatch": (dict(entropy_coef=0.0), {"normalize_advantage_per_mini_batch": True}, None),
}


@pytest.mark.parametrize("case", list(CASES))
def test_sync_free_update_equals_rsl_rl_update(case):
    changes, algorithm, want_lr = CASES[case]
    # today's path: rsl-rl's PPO.update with plain Adam and a float LR
    ref = _filled(False, {**changes, "fused_adam": False}, algorithm)
    new = _filled(True, changes, algorithm)
    assert not ref.sync_free_update and new.sync_free_update
    for a, b in zip(algorithm_state(ref).values(), algorithm_state(new).values(), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)  # same start: seed, network, storage
    torch.testing.assert_close(ref.storage.advantages, new.storage.advantages, rtol=0, atol=0)

    torch.manual_seed(1)
    ref_losses = ref.update()
    torch.manual_seed(1)
    new_losses = new.update()

    assert new_losses.keys() == ref_losses.keys() == {"value", "surrogate", "entropy"}
    for k, v in ref_losses.items():
        assert new_losses[k] == pytest.approx(v, rel=LOSS_RTOL, abs=1e-9), k
    assert new.learning_rate == pytest.approx(ref.learning_rate, rel=1e-12)
    if want_lr is not None:
        assert ref.learning_rate == pytest.approx(want_lr, rel=1e-12)  # the case does what it says
    ref_state, new_state = algorithm_state(ref), algorithm_state(new)
    assert ref_state.keys() == new_state.keys()
    for k, a in ref_state.items():
        torch.testing.assert_close(new_state[k], a, rtol=1e-6, atol=1e-9, msg=k)
    assert new.last_stats == pytest.approx(ref.last_stats, rel=LOSS_RTOL, abs=1e-9)
    # the optimizer's LR is a float again (checkpoints unchanged), equal to the property
    assert all(type(g["lr"]) is float and g["lr"] == new.learning_rate for g in new.optimizer.param_groups)


def test_multi_gpu_path_equals_rsl_rl_update(tmp_path):
    """The distributed branches (KL all-reduce, rank 0's float32 LR broadcast) on a 1-process gloo group."""
    import torch.distributed as dist

    dist.init_process_group("gloo", init_method=f"file://{tmp_path / 'pg'}", rank=0, world_size=1)
    try:
        multi = {"global_rank": 0, "local_rank": 0, "world_size": 1}
        for changes in (dict(desired_kl=1e-6), dict(desired_kl=10.0, max_lr=2e-3)):
            ref = _filled(False, {**changes, "fused_adam": False}, multi_gpu=multi)
            new = _filled(True, changes, multi_gpu=multi)
            assert ref.is_multi_gpu and new.is_multi_gpu
            torch.manual_seed(1)
            ref_losses = ref.update()
            torch.manual_seed(1)
            assert new.update() == pytest.approx(ref_losses, rel=LOSS_RTOL, abs=1e-9)
            assert new.learning_rate == ref.learning_rate != 1e-3
            for k, a in algorithm_state(ref).items():
                torch.testing.assert_close(algorithm_state(new)[k], a, rtol=1e-6, atol=1e-9, msg=k)
    finally:
        dist.destroy_process_group()


def test_sync_free_update_reads_the_device_once(monkeypatch):
    """Every tensor -> Python conversion is counted: one ``tolist`` at the end, vs several per minibatch
    in rsl-rl's loop (each is a host sync on CUDA)."""
    new, ref = _filled(True, {}), _filled(False, {})
    with monkeypatch.context() as m, SyncOpTrace() as trace:  # also the syncs inside aten ops
        calls = spy_reads(m)
        new._sync_free_update()
        new_calls, new_ops = list(calls), list(trace.ops)
        calls.clear()
        PPO.update(ref)
    assert new_calls == ["tolist"]
    assert new_ops == []  # each minibatch samples actions: with torch.normal, one sync each
    assert (
        len(calls) >= 3 * BASE.num_learning_epochs * BASE.num_mini_batches
    )  # 3 loss .item() + the KL branch


@torch.no_grad()
def _rollout_stats_before(alg: FastPPO, max_samples: int = 8192) -> dict[str, float]:
    """``FastPPO.rollout_stats`` and ``MixtureOfExperts.gate_stats`` as they were (one read per value)."""
    st, actor = alg.storage, alg._raw_actor
    idx = torch.randperm(st.num_envs * st.num_transitions_per_env, device=alg.device)[:max_samples]
    obs = st.observations.flatten(0, 1)[idx]
    old = tuple(p.flatten(0, 1)[idx] for p in st.distribution_params)
    actor(obs, stochastic_output=True)
    stats = {"kl": actor.get_kl_divergence(old, actor.output_distribution_params).mean().item()}
    for name, model in (("actor", actor), ("critic", alg._raw_critic)):
        stats.update({f"{name}_{k}": v for k, v in _gate_stats_before(model, obs).items()})
    return stats


def _gate_stats_before(model, obs) -> dict[str, float]:
    g = model.mlp.gate_weights(model.get_latent(obs))
    entropy = -(g * torch.log(g.clamp_min(1e-12))).sum(-1).mean()
    load = g.mean(0)
    stats = {"gate_entropy": entropy.item(), "expert_load_max": load.max().item()}
    stats.update({f"expert_load_{e}": v for e, v in enumerate(load.tolist())})
    return stats


def test_rollout_stats_read_the_device_once_with_the_same_values(monkeypatch):
    alg = _filled(True, {})
    alg.update()  # the statistics are taken after an update, on the rollout still in the storage
    torch.manual_seed(5)
    before = _rollout_stats_before(alg)
    torch.manual_seed(5)
    with monkeypatch.context() as m:
        calls = spy_reads(m)
        stats = alg.rollout_stats()
    assert calls == ["tolist"]
    assert list(stats) == list(before) and len(stats) == 1 + 2 * (2 + TINY.num_experts)
    assert stats == before  # exact
    assert all(type(v) is float for v in stats.values())
    obs = alg.storage.observations.flatten(0, 1)
    for model in (alg._raw_actor, alg._raw_critic):  # the public per-model dict is unchanged too
        assert model.gate_stats(obs) == _gate_stats_before(model, obs)


@pytest.mark.parametrize("sync_free", [True, False])
def test_flag_selects_the_update(sync_free, monkeypatch):
    alg = _filled(sync_free, {})
    seen = []
    monkeypatch.setattr(PPO, "update", lambda self: seen.append("rsl-rl") or {})
    monkeypatch.setattr(FastPPO, "_sync_free_update", lambda self: seen.append("sync-free") or {})
    alg.update()
    assert seen == ["sync-free" if sync_free else "rsl-rl"]
    assert (
        build_train_cfg(replace(BASE, sync_free_update=sync_free))["algorithm"]["sync_free_update"]
        is sync_free
    )


@pytest.mark.parametrize("fused", [True, False])
def test_adam_flags_per_path_and_after_loading_the_other_paths_checkpoint(fused):
    """CPU: the sync-free update always uses fused Adam (capturable is CUDA-only); rsl-rl's path plain or
    fused Adam as configured. Loading a checkpoint written by the other path keeps this instance's flags."""
    new, ref = _filled(True, {"fused_adam": fused}), _filled(False, {"fused_adam": fused})
    assert new.optimizer.param_groups[0]["fused"] is True and not new.optimizer.param_groups[0]["capturable"]
    assert ref.optimizer.param_groups[0]["fused"] is (True if fused else None)
    new.update()
    ref.update()
    saved_new, saved_ref = new.save(), ref.save()
    new.load(saved_ref, None, strict=True)
    ref.load(saved_new, None, strict=True)
    assert new.optimizer.param_groups[0]["fused"] is True
    assert ref.optimizer.param_groups[0]["fused"] is (True if fused else None)
    assert new.learning_rate == saved_ref["optimizer_state_dict"]["param_groups"][0]["lr"]
    for alg in (new, ref):  # and both go on training (on the rollout still in the storage)
        assert all(v == v for v in alg.update().values())


def test_unsupported_option_falls_back_to_rsl_rl_with_a_warning():
    with pytest.warns(UserWarning, match="sync_free_update: optimizer SGD is not supported"):
        alg = _filled(True, {}, {"optimizer": "sgd"})
    assert not alg.sync_free_update


def test_adapt_ppo_requires_the_sync_free_loop():
    """AdaptPPO adds its terms through ``_extra_losses`` (tests/training/test_adapt_sync_free_update.py)."""
    from fast_warp.training.adapt_ppo import AdaptPPO

    assert AdaptPPO.requires_sync_free_update and not FastPPO.requires_sync_free_update
    assert "update" not in AdaptPPO.__dict__ and "_sync_free_update" not in AdaptPPO.__dict__


def test_update_bench_runs_on_cpu(capsys):
    from fast_warp.bench.__main__ import main

    main(["update", "--device", "cpu", "--preset", "cpu", "--num_worlds", "8", "--updates", "1",
          "--warmup", "0", "--variants", "rsl-rl,sync-free"])  # fmt: skip
    out = capsys.readouterr().out
    assert "| variant | update | Adam | precision | median s | min s | vs first row | syncs |" in out
    assert "| rsl-rl | rsl-rl PPO.update | plain | FP32 |" in out
    assert "| sync-free | sync-free | fused | FP32 |" in out
    with pytest.raises(SystemExit):
        main(["update", "--device", "cpu", "--variants", "nope"])


@pytest.mark.parametrize("sync_free", [False, True])
def test_both_paths_start_at_the_clamped_learning_rate(sync_free):
    """rsl-rl builds Adam with the raw rate, then clamps ``learning_rate``: Adam must start clamped too."""
    alg = _filled(sync_free, dict(learning_rate=5e-2, max_lr=1e-2, schedule="fixed"))
    assert alg.learning_rate == 1e-2
    assert all(g["lr"] == 1e-2 for g in alg.optimizer.param_groups)
    alg.update()
    assert all(g["lr"] == 1e-2 for g in alg.optimizer.param_groups)
