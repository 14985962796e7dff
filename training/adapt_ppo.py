"""FAST adaptation objective: PPO + λ_p·Σ_l L_Parseval(W_l) + λ_k·E_s[KL(π(·|s) ‖ π_b(·|s))].

rsl-rl 5.5's ``PPO.update`` builds its loss in one monolithic loop with no hook, so ``AdaptPPO.update`` is
a faithful re-implementation of it (same minibatching, adaptive learning rate, clipped surrogate and value
losses, gradient clipping, normaliser updates) with the two extra terms added to the loss. RND and
symmetry augmentation are not supported (FAST uses neither). The KL term is evaluated on the PPO
minibatch states, i.e. on the state distribution of the adapted policy's own rollouts.
``AdaptPPO`` derives from the pretraining ``FastPPO`` (an rsl-rl PPO subclass) for its LR bounds and the
post-update statistics its runner logs.

Reductions (what the coefficients multiply): the KL term is the *mean over minibatch samples* of the
closed-form diagonal-Gaussian KL *summed over action dimensions* (``gaussian_kl``); the Parseval term is
the *sum over hidden layers* of ‖G_l − sI‖²_F (a sum over matrix entries; ``parseval_penalty``). The PPO
surrogate is a mean over samples, so λ_k·KL is on the same per-sample scale, while λ_p·Parseval grows
with the layer widths.

With ``log_grad_norms`` the first minibatch of every update also reports ‖∇_θ L‖₂ over the trainable actor
parameters, separately for the PPO actor loss (surrogate − entropy bonus), λ_k·KL and λ_p·Parseval
(before gradient clipping): whether the regularisers bind is read from these ratios.
"""

from __future__ import annotations

import torch
import torch.nn as nn

# The settings live in a torch-free module (fast --help); re-exported here for existing imports.
from fast_warp.training.adapt_config import (  # noqa: F401
    ALL_VARIANTS,
    EXTRA_VARIANTS,
    PAPER_COEFS,
    RESIDUAL_INITS,
    RESIDUAL_VARIANTS,
    STD_MODES,
    VARIANTS,
    AdaptConfig,
)
from fast_warp.training.parseval import parseval_penalty
from fast_warp.training.ppo import FastPPO
from fast_warp.training.residual import ResidualModel


class AdaptPPO(FastPPO):
    """PPO with the FAST Parseval and KL-to-base terms. With both coefficients 0 it is plain PPO."""

    supports_sync_free_update = False  # its own loop (host reads per minibatch); sync_free_update is ignored

    def __init__(
        self,
        *args,
        parseval_coef: float = 0.0,
        parseval_scale: float = 2.0,
        kl_coef: float = 0.0,
        log_grad_norms: bool = False,
        **kwargs,
    ) -> None:
        if kwargs.get("rnd_cfg") or kwargs.get("symmetry_cfg"):
            raise ValueError("AdaptPPO supports neither RND nor symmetry augmentation.")
        super().__init__(*args, **kwargs)
        self.parseval_coef = parseval_coef
        self.parseval_scale = parseval_scale
        self.kl_coef = kl_coef
        self.log_grad_norms = log_grad_norms and isinstance(self._raw_actor, ResidualModel)
        if (parseval_coef or kl_coef) and not isinstance(self._raw_actor, ResidualModel):
            raise TypeError("Parseval/KL terms need a ResidualModel actor.")

    def adaptation_loss(self) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """λ_p·Parseval + λ_k·KL for the actor's last stochastic forward, and the raw terms for logging."""
        actor = self._raw_actor
        if not isinstance(actor, ResidualModel):
            return torch.zeros((), device=self.device), {}
        parseval = parseval_penalty(actor.mlp, self.parseval_scale)
        kl = actor.kl_to_base().mean()
        terms = {
            "parseval_loss": parseval,
            "kl_to_base": kl,
            "residual_norm": actor.residual_mean.norm(dim=-1).mean(),
        }
        return self.parseval_coef * parseval + self.kl_coef * kl, terms

    def gradient_norms(
        self, ppo_actor_loss: torch.Tensor, terms: dict[str, torch.Tensor]
    ) -> dict[str, torch.Tensor]:
        """‖∇L‖₂ over the trainable actor parameters of the PPO actor loss, λ_k·KL and λ_p·Parseval (the
        graph is kept for the real backward pass)."""
        params = [p for p in self.actor.parameters() if p.requires_grad]

        def norm(loss: torch.Tensor) -> torch.Tensor:
            if not loss.requires_grad:
                return torch.zeros((), device=self.device)
            grads = torch.autograd.grad(loss, params, retain_graph=True, allow_unused=True)
            return torch.sqrt(sum(g.detach().square().sum() for g in grads if g is not None))

        return {
            "grad_norm_ppo": norm(ppo_actor_loss),
            "grad_norm_kl": norm(self.kl_coef * terms["kl_to_base"]),
            "grad_norm_parseval": norm(self.parseval_coef * terms["parseval_loss"]),
        }

    def update(self) -> dict[str, float]:
        """One PPO update with the adaptation loss; returns the loss dict and refreshes ``last_stats``."""
        loss_dict = self._ppo_update()
        self.last_stats = self.rollout_stats()  # what FastPPO.update adds after PPO.update
        return loss_dict

    def _ppo_update(self) -> dict[str, float]:
        """rsl-rl 5.5 ``PPO.update`` (no RND/symmetry) with ``adaptation_loss`` added to the loss."""
        sums: dict[str, float] = {}
        firsts: dict[str, float] = {}  # measured on the first minibatch only
        if self.actor.is_recurrent or self.critic.is_recurrent:
            generator = self.storage.recurrent_mini_batch_generator(
                self.num_mini_batches, self.num_learning_epochs
            )
        else:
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

                # Clipped surrogate (PPO)
                ratio = torch.exp(actions_log_prob - torch.squeeze(batch.old_actions_log_prob))
                advantages = torch.squeeze(batch.advantages)
                surrogate = -advantages * ratio
                surrogate_clipped = -advantages * torch.clamp(
                    ratio, 1.0 - self.clip_param, 1.0 + self.clip_param
                )
                surrogate_loss = torch.max(surrogate, surrogate_clipped).mean()

                # Value function loss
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
                # FAST: the only change to PPO's loss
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

    def _adapt_learning_rate(
        self, old_params: tuple[torch.Tensor, ...], params: tuple[torch.Tensor, ...]
    ) -> None:
        """PPO's KL-adaptive learning rate (identical thresholds and factors to rsl-rl)."""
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
