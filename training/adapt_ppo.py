"""FAST adaptation objective: PPO + λ_p·Σ_l L_Parseval(W_l) + λ_k·E_s[KL(π(·|s) ‖ π_b(·|s))].

rsl-rl 5.5's ``PPO.update`` builds its loss in one monolithic loop with no hook, so ``AdaptPPO`` derives
from the pretraining ``FastPPO`` and adds the two terms through the ``_extra_losses`` hook of
``FastPPO._sync_free_update``, rsl-rl's loop re-implemented without host syncs (same minibatching,
adaptive learning rate, clipped surrogate and value losses, gradient clipping, normaliser updates); it
always runs that loop (``sync_free_update`` is ignored) and refuses what the loop cannot run: RND,
symmetry augmentation (FAST uses neither), recurrent models, a non-Adam optimizer. The KL term is
evaluated on the PPO minibatch states, i.e. on the state distribution of the adapted policy's own
rollouts. ``FastPPO`` also gives it the LR bounds and the post-update statistics its runner logs.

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

# The settings live in a torch-free module (fast --help); re-exported here for existing imports.
from fast_warp.training.adapt_config import (  # noqa: F401
    ALL_VARIANTS,
    EXTRA_VARIANTS,
    PAPER_COEFS,
    RESIDUAL_INITS,
    RESIDUAL_VARIANTS,
    RETAIN_COEFS,
    STD_MODES,
    VARIANTS,
    AdaptConfig,
)
from fast_warp.training.parseval import parseval_penalty
from fast_warp.training.ppo import FastPPO
from fast_warp.training.residual import ResidualModel


class AdaptPPO(FastPPO):
    """PPO with the FAST Parseval and KL-to-base terms. With both coefficients 0 it is plain PPO."""

    requires_sync_free_update = True  # its terms are in FastPPO's sync-free loop only; the flag is ignored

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

    def _graph_key(self) -> tuple:
        """FastPPO's, and the adaptation terms' coefficients (constants of a captured update)."""
        coefs = (self.parseval_coef, self.parseval_scale, self.kl_coef, self.log_grad_norms)
        return (*super()._graph_key(), *coefs)

    def _extra_losses(
        self, minibatch: int, ppo_losses: dict[str, torch.Tensor]
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor], dict[str, torch.Tensor]]:
        """FastPPO's loss hook: ``adaptation_loss`` (the only change to PPO's loss) and its raw terms, and
        with ``log_grad_norms`` the ``gradient_norms`` of the first minibatch."""
        extra_loss, terms = self.adaptation_loss()
        grad_norms = {}
        if self.log_grad_norms and minibatch == 0:
            ppo_actor_loss = ppo_losses["surrogate"] - self.entropy_coef * ppo_losses["entropy"]
            grad_norms = self.gradient_norms(ppo_actor_loss, terms)
        return extra_loss, terms, grad_norms
