"""AdaptPPO on FastPPO's sync-free loop (``_extra_losses`` hook) is the adaptation update it had before:
same parameters, Adam state, learning rate and loss dict, bit for bit on CPU, for every variant the adapt
CLI trains with AdaptPPO. The reference is AdaptPPO's own loop as it was (commit da97b24), kept below."""

from __future__ import annotations

import contextlib
import io
from dataclasses import replace

import pytest
import torch
import torch.nn as nn

from fast_warp.training.adapt_ppo import EXTRA_VARIANTS, VARIANTS, AdaptConfig, AdaptPPO
from fast_warp.training.checkpoint import save_checkpoint
from fast_warp.training.ppo import FastPPO, ModelConfig, TrainConfig, build_train_cfg

from . import (  # noqa: F401 (one_torch_thread: autouse fixture)
    ToyEnv,
    ToyEnvConfig,
    algorithm_state,
    collect_rollout,
    one_torch_thread,
    spy_reads,
)


class OldAdaptPPO(AdaptPPO):
    """AdaptPPO's update before the sync-free loop: rsl-rl 5.5's ``PPO.update`` re-implemented with
    ``adaptation_loss`` added, a float learning rate and ``.item()`` reads every minibatch (verbatim but
    for the recurrent branch, which the new AdaptPPO refuses and no variant uses)."""

    requires_sync_free_update = False  # the old flags: sync_free_update off, Adam as fused_adam says

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **{**kwargs, "sync_free_update": False})

    def update(self) -> dict[str, float]:
        loss_dict = self._ppo_update()
        self.last_stats = self.rollout_stats()
        return loss_dict

    def _ppo_update(self) -> dict[str, float]:
        sums: dict[str, float] = {}
        firsts: dict[str, float] = {}
        generator = self.storage.mini_batch_generator(self.num_mini_batches, self.num_learning_epochs)
        for i, batch in enumerate(generator):
            if self.normalize_advantage_per_mini_batch:
                with torch.no_grad():
                    batch.advantages = (batch.advantages - batch.advantages.mean()) / (
                        batch.advantages.std() + 1e-8
                    )
            with torch.amp.autocast(
                device_type=torch.device(self.device).type,
                enabled=self.use_mixed_precision,
                dtype=torch.bfloat16,
            ):
                self.actor(
                    batch.observations,
                    masks=batch.masks,
                    hidden_state=batch.hidden_states[0],
                    stochastic_output=True,
                )
                actions_log_prob = self.actor.get_output_log_prob(batch.actions)
                values = self.critic(
                    batch.observations, masks=batch.masks, hidden_state=batch.hidden_states[1]
                )
                distribution_params = self.actor.output_distribution_params
                entropy = self.actor.output_entropy
                if self.desired_kl is not None and self.schedule == "adaptive":
                    self._adapt_learning_rate(batch.old_distribution_params, distribution_params)
                ratio = torch.exp(actions_log_prob - torch.squeeze(batch.old_actions_log_prob))
                advantages = torch.squeeze(batch.advantages)
                surrogate = -advantages * ratio
                surrogate_clipped = -advantages * torch.clamp(
                    ratio, 1.0 - self.clip_param, 1.0 + self.clip_param
                )
                surrogate_loss = torch.max(surrogate, surrogate_clipped).mean()
                if self.use_clipped_value_loss:
                    value_clipped = batch.values + (values - batch.values).clamp(
                        -self.clip_param, self.clip_param
                    )
                    value_losses = (values - batch.returns).pow(2)
                    value_losses_clipped = (value_clipped - batch.returns).pow(2)
                    value_loss = torch.max(value_losses, value_losses_clipped).mean()
                else:
                    value_loss = (batch.returns - values).pow(2).mean()
                loss = surrogate_loss + self.value_loss_coef * value_loss - self.entropy_coef * entropy.mean()
                extra_loss, terms = self.adaptation_loss()
                loss = loss + extra_loss
                grad_norms = {}
                if self.log_grad_norms and i == 0:
                    ppo_actor_loss = surrogate_loss - self.entropy_coef * entropy.mean()
                    grad_norms = self.gradient_norms(ppo_actor_loss, terms)
            self.optimizer.zero_grad()
            loss.backward()
            if self.is_multi_gpu:
                self.reduce_parameters()
            nn.utils.clip_grad_norm_(self.actor.parameters(), self.max_grad_norm)
            nn.utils.clip_grad_norm_(self.critic.parameters(), self.max_grad_norm)
            self.optimizer.step()
            logged = {"value": value_loss, "surrogate": surrogate_loss, "entropy": entropy.mean(), **terms}
            for key, val in logged.items():
                sums[key] = sums.get(key, 0.0) + val.item()
            firsts.update({key: val.item() for key, val in grad_norms.items()})
        obs = self.storage.observations.flatten(0, 1)
        self.actor.update_normalization(obs)
        self.critic.update_normalization(obs)
        self.storage.clear()
        num_updates = self.num_learning_epochs * self.num_mini_batches
        return {**{key: val / num_updates for key, val in sums.items()}, **firsts}

    def _adapt_learning_rate(self, old_params, params) -> None:
        with torch.inference_mode():
            kl_mean = torch.mean(self.actor.get_kl_divergence(old_params, params))
            if self.is_multi_gpu:
                torch.distributed.all_reduce(kl_mean, op=torch.distributed.ReduceOp.SUM)
                kl_mean /= self.gpu_world_size
            if self.gpu_global_rank == 0:
                if kl_mean > self.desired_kl * 2.0:
                    self.learning_rate = max(1e-5, self.learning_rate / 1.5)
                elif self.desired_kl / 2.0 > kl_mean > 0.0:
                    self.learning_rate = min(1e-2, self.learning_rate * 1.5)
            if self.is_multi_gpu:
                lr_tensor = torch.tensor(self.learning_rate, device=self.device)
                torch.distributed.broadcast(lr_tensor, src=0)
                self.learning_rate = lr_tensor.item()
            for param_group in self.optimizer.param_groups:
                param_group["lr"] = self.learning_rate


TINY = ModelConfig(num_experts=2, hidden_dims=(16, 8))
# 2 epochs x 2 minibatches of 16 samples (8 worlds x 4 steps)
TRAIN = TrainConfig(actor=TINY, critic=TINY, num_steps_per_env=4, num_learning_epochs=2, num_mini_batches=2)
STRONG = {"parseval_coef": 1e-2, "kl_coef": 1.0}  # coefficients that move the result (the paper's barely do)
ADAPT_VARIANTS = tuple(v for v in VARIANTS + EXTRA_VARIANTS if v != "frozen")  # frozen trains nothing
CASES = {  # name: (variant, AdaptConfig changes, TrainConfig changes)
    **{v: (v, {}, {}) for v in ADAPT_VARIANTS},
    **{f"fast_std_{m}": ("fast", {"std_mode": m}, {}) for m in ("shared", "learned")},
    "kl_std_learned": ("kl", {"std_mode": "learned"}, {}),
    "fast_lr_lowers": ("fast", {}, {"desired_kl": 1e-6}),
    "fast_lr_raises_to_max": ("fast", {}, {"desired_kl": 10.0, "max_lr": 2e-3}),
    "fast_fixed_lr": ("fast", {}, {"schedule": "fixed"}),
    "fast_bf16_unclipped_value": ("fast", {}, {"bf16": True, "use_clipped_value_loss": False}),
    "finetune_lr_lowers": ("finetune", {}, {"desired_kl": 1e-6}),
}
TERM_KEYS = ("parseval_loss", "kl_to_base", "residual_norm")
GRAD_KEYS = ("grad_norm_ppo", "grad_norm_kl", "grad_norm_parseval")


@pytest.fixture(scope="module")
def base_path(tmp_path_factory) -> str:
    """A 'pretrained' base for the toy env: a fresh FastPPO actor in the fast_warp checkpoint format."""
    torch.manual_seed(0)
    env = ToyEnv(ToyEnvConfig(num_worlds=8))
    cfg = build_train_cfg(TRAIN)
    cfg["multi_gpu"] = None
    with contextlib.redirect_stdout(io.StringIO()):
        alg = FastPPO.construct_algorithm(env.get_observations(), env, cfg, "cpu")
    alg.actor.update_normalization(env.get_observations())
    path = tmp_path_factory.mktemp("base") / "base.pt"
    state = alg.save()  # actor, critic, optimizer
    save_checkpoint(path, state, config={}, obs_layouts=None, obs_dims={"actor": 8, "critic": 11})
    return str(path)


def _build(cls: type, base: str, variant: str, adapt_changes: dict, train_changes: dict):
    """The algorithm ``fast_warp.adapt.variant_train_cfg`` configures for ``variant``, built from seed 0,
    the residual's last layer (zero at init) and hidden layers perturbed so that every term binds."""
    from fast_warp.adapt import variant_train_cfg

    adapt = AdaptConfig(variant=variant, residual_hidden_dims=(16, 8), **{**STRONG, **adapt_changes})
    cfg = variant_train_cfg(replace(TRAIN, **train_changes), adapt, base)
    cfg["algorithm"]["class_name"] = f"{__name__}:{cls.__name__}"
    cfg["multi_gpu"] = None
    torch.manual_seed(0)
    env = ToyEnv(ToyEnvConfig(num_worlds=8))
    with contextlib.redirect_stdout(io.StringIO()):
        alg = cls.construct_algorithm(env.get_observations(), env, cfg, "cpu")
    if adapt.is_residual:
        with torch.no_grad():
            mlp = alg._raw_actor.mlp
            mlp[-1].weight.normal_(0.0, 0.1)
            mlp[0].weight.mul_(1.2)  # away from the Parseval optimum of the orthogonal init
    return alg, env


def _train(alg, env, iterations: int = 2) -> list[dict[str, float]]:
    losses = []
    for it in range(iterations):
        torch.manual_seed(10 + it)  # the same action samples and minibatch permutations for both
        collect_rollout(alg, env, TRAIN.num_steps_per_env)
        losses.append(alg.update())
    return losses


@pytest.mark.parametrize("case", list(CASES))
def test_adapt_update_equals_its_previous_loop(base_path, case):
    variant, adapt_changes, train_changes = CASES[case]
    ref, ref_env = _build(OldAdaptPPO, base_path, variant, adapt_changes, train_changes)
    new, new_env = _build(AdaptPPO, base_path, variant, adapt_changes, train_changes)
    assert new.sync_free_update and not ref.sync_free_update
    assert all(g["fused"] for alg in (ref, new) for g in alg.optimizer.param_groups)  # the CLI's default
    for k, a in algorithm_state(ref).items():
        torch.testing.assert_close(algorithm_state(new)[k], a, rtol=0, atol=0, msg=k)  # same start

    ref_losses, new_losses = _train(ref, ref_env), _train(new, new_env)

    residual = AdaptConfig(variant=variant).is_residual
    want_keys = ["value", "surrogate", "entropy", *(TERM_KEYS + GRAD_KEYS if residual else ())]
    for ref_l, new_l in zip(ref_losses, new_losses, strict=True):
        assert list(ref_l) == list(new_l) == want_keys  # keys and order: what the runner logs
        assert new_l == ref_l  # exact
    assert new.learning_rate == ref.learning_rate
    if "desired_kl" in train_changes or "schedule" in train_changes:
        assert (new.learning_rate == TRAIN.learning_rate) == (train_changes.get("schedule") == "fixed")
    ref_state, new_state = algorithm_state(ref), algorithm_state(new)
    assert ref_state.keys() == new_state.keys()
    for k, a in ref_state.items():
        torch.testing.assert_close(new_state[k], a, rtol=0, atol=0, msg=k)
    assert new.last_stats == ref.last_stats
    assert all(type(g["lr"]) is float and g["lr"] == new.learning_rate for g in new.optimizer.param_groups)
    if residual:
        p, k = AdaptConfig(variant=variant, **STRONG).coefs()
        assert (new_losses[-1]["grad_norm_parseval"] > 0) == (p > 0)  # the terms were active
        assert (new_losses[-1]["grad_norm_kl"] > 0) == (k > 0)
        assert new_losses[-1]["parseval_loss"] > 0 and new_losses[-1]["kl_to_base"] > 0


def test_plain_adam_matches_to_rounding(base_path):
    """``fused_adam=False``: the old loop ran plain Adam with a float LR, the sync-free loop on CPU runs
    fused Adam (a tensor LR needs it): equal to rounding, as FastPPO's sync-free update vs rsl-rl's."""
    ref, ref_env = _build(OldAdaptPPO, base_path, "fast", {}, {"fused_adam": False})
    new, new_env = _build(AdaptPPO, base_path, "fast", {}, {"fused_adam": False})
    assert not ref.optimizer.param_groups[0]["fused"] and new.optimizer.param_groups[0]["fused"]
    ref_losses, new_losses = _train(ref, ref_env), _train(new, new_env)
    for ref_l, new_l in zip(ref_losses, new_losses, strict=True):
        assert new_l == pytest.approx(ref_l, rel=1e-5, abs=1e-8)
    assert new.learning_rate == pytest.approx(ref.learning_rate, rel=1e-12)
    for k, a in algorithm_state(ref).items():
        torch.testing.assert_close(algorithm_state(new)[k], a, rtol=1e-5, atol=1e-7, msg=k)


def test_regularisers_change_the_update(base_path):
    """The equality above is not vacuous: with the terms off, the same start gives other parameters."""
    on, on_env = _build(AdaptPPO, base_path, "fast", {}, {})
    off, off_env = _build(AdaptPPO, base_path, "fast", {"parseval_coef": 0.0, "kl_coef": 0.0}, {})
    _train(on, on_env), _train(off, off_env)
    actor = [torch.cat([p.detach().flatten() for p in a.actor.parameters()]) for a in (on, off)]
    assert not torch.equal(*actor)


def test_adapt_update_reads_the_device_once(base_path, monkeypatch):
    """One ``tolist`` for the whole update (losses, FAST terms, gradient norms, LR), vs the old loop's
    ``.item()`` reads every minibatch."""
    new, new_env = _build(AdaptPPO, base_path, "fast", {}, {})
    ref, ref_env = _build(OldAdaptPPO, base_path, "fast", {}, {})
    for alg, env in ((new, new_env), (ref, ref_env)):
        torch.manual_seed(10)
        collect_rollout(alg, env, TRAIN.num_steps_per_env)
    with monkeypatch.context() as m:
        calls = spy_reads(m)
        new._sync_free_update()
        new_calls = list(calls)
        calls.clear()
        ref._ppo_update()
    assert new_calls == ["tolist"]
    assert len(calls) > 6 * TRAIN.num_learning_epochs * TRAIN.num_mini_batches


def test_adapt_ppo_always_runs_the_sync_free_loop_and_refuses_what_it_cannot(base_path):
    alg, _ = _build(AdaptPPO, base_path, "fast", {}, {"sync_free_update": False})
    assert alg.sync_free_update  # the flag is ignored: there is no rsl-rl update with the FAST terms
    with pytest.raises(ValueError, match="AdaptPPO: optimizer SGD is not supported"):
        from fast_warp.adapt import variant_train_cfg

        cfg = variant_train_cfg(TRAIN, AdaptConfig(variant="scratch"), base_path)
        cfg["algorithm"]["optimizer"] = "sgd"
        cfg["multi_gpu"] = None
        env = ToyEnv(ToyEnvConfig(num_worlds=8))
        with contextlib.redirect_stdout(io.StringIO()):
            AdaptPPO.construct_algorithm(env.get_observations(), env, cfg, "cpu")
