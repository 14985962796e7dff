"""PPO for FAST through rsl-rl-lib 5.5: the rsl-rl ``train_cfg`` builder, a thin PPO subclass
(configurable LR bounds, TF32, post-update KL / gate statistics, sync-free update and rollout) and a
runner subclass with the progress bar of ``training/progress.py`` and atomic, validated checkpoints."""

from __future__ import annotations

import contextlib
import functools
import io
import os
import signal
import sys
import time
import warnings
from collections.abc import Callable

import torch
import torch.nn as nn
from rsl_rl.algorithms import PPO
from rsl_rl.runners import OnPolicyRunner

from fast_warp.training import checkpoint as ckpt
from fast_warp.training.config import (  # noqa: F401 (re-exported)
    OBS_GROUPS,
    ModelConfig,
    TrainConfig,
    train_preset,
)
from fast_warp.training.distribution import CLASS_NAME as DISTRIBUTION_CLASS
from fast_warp.training.progress import (
    ProgressLogger,
    StopOnSignal,
    TimeBudgetReached,
)
from fast_warp.training.safe_classes import allowed_config
from fast_warp.training.update_graph import EXCLUDES_COMPILE, UpdateGraph, graph_refusals


def _model_cfg(m: ModelConfig) -> dict:
    cfg = {
        "hidden_dims": list(m.hidden_dims),
        "activation": m.activation,
        "obs_normalization": m.obs_normalization,
        "obs_clip": m.obs_clip,
        "obs_std_floor": m.obs_std_floor,
    }
    if m.kind == "mlp":
        return {"class_name": "fast_warp.training.moe:TrackingMLPModel", **cfg}
    return {
        "class_name": "fast_warp.training.moe:MoEModel",
        "num_experts": m.num_experts,
        "gate_hidden_ratio": m.gate_hidden_ratio,
        **({} if m.gate_hidden_dim is None else {"gate_hidden_dim": m.gate_hidden_dim}),
        **cfg,
    }


def build_train_cfg(cfg: TrainConfig) -> dict:
    """The rsl-rl 5.5 ``train_cfg`` dict for ``OnPolicyRunner`` (actor on "policy", critic on "critic")."""
    actor = _model_cfg(cfg.actor)
    actor["distribution_cfg"] = {
        "class_name": DISTRIBUTION_CLASS,  # samples without a host read
        "init_std": cfg.init_noise_std,
        "std_type": "scalar",
    }
    return {
        "num_steps_per_env": cfg.num_steps_per_env,
        "max_iterations": cfg.max_iterations,
        "save_interval": cfg.save_interval,
        "experiment_name": cfg.experiment_name,
        "logger": "tensorboard",
        # per env step in rsl-rl's loop (host reads); FastPPO checks once per rollout instead
        "check_for_nan": not cfg.sync_free_collection,
        "torch_compile_mode": cfg.torch_compile_mode,
        "obs_groups": {k: list(v) for k, v in OBS_GROUPS.items()},  # own lists per cfg
        "actor": actor,
        "critic": _model_cfg(cfg.critic),
        "algorithm": {
            "class_name": "fast_warp.training.ppo:FastPPO",
            "num_learning_epochs": cfg.num_learning_epochs,
            "num_mini_batches": cfg.num_mini_batches,
            "clip_param": cfg.clip_param,
            "gamma": cfg.gamma,
            "lam": cfg.lam,
            "value_loss_coef": cfg.value_loss_coef,
            "entropy_coef": cfg.entropy_coef,
            "learning_rate": cfg.learning_rate,
            "max_grad_norm": cfg.max_grad_norm,
            "use_clipped_value_loss": cfg.use_clipped_value_loss,
            "schedule": cfg.schedule,
            "desired_kl": cfg.desired_kl,
            "min_lr": cfg.min_lr,
            "max_lr": cfg.max_lr,
            "use_mixed_precision": cfg.bf16,
            "tf32": cfg.tf32,
            "sync_free_update": cfg.sync_free_update,
            "fused_adam": cfg.fused_adam,
            "sync_free_collection": cfg.sync_free_collection,
            "cuda_graph_update": cfg.cuda_graph_update,
        },
    }


POLICY_ACTIONS = "actions"  # the NaN record's entry for the policy's own output (the others are the env's)


class FastPPO(PPO):
    """rsl-rl PPO plus: LR clamped to [min_lr, max_lr], TF32 on CUDA, observations copied at ``act()``
    (safe with envs that refresh buffers in place), ``last_stats`` (post-update KL, normaliser update
    included, and gate statistics) after every ``update()`` and, by default, a sync-free ``update()``.

    rsl-rl's adaptive schedule hard-codes its bounds to [1e-5, 1e-2] (the paper's values). Rather than
    fork ``update()``, ``learning_rate`` is a property whose setter clamps, so the value rsl-rl writes
    into the optimizer's param groups is already bounded; effective range = intersection of both.

    ``sync_free_update`` (default): ``update()`` runs ``_sync_free_update``, rsl-rl 5.5.1's loop with the
    same per-minibatch math but no host sync inside it (rsl-rl reads every loss with ``.item()`` and
    branches on the KL in Python): losses are summed on the device and the adaptive learning rate is a
    device tensor that Adam reads directly; both are read once, after the loop. RND, symmetry
    augmentation, recurrent models and optimizers other than Adam fall back to rsl-rl's ``update()``
    (with a warning). ``fused_adam``: Adam with ``fused=True`` (one kernel per step). A tensor learning
    rate needs fused or capturable Adam, so a sync-free update on CUDA without ``fused_adam`` uses
    ``capturable=True`` (foreach); on CPU, where capturable is unsupported, it is always fused.

    ``sync_free_collection`` (default): the rollout's NaN check of the env's outputs (rsl-rl's
    ``check_for_nan``, four host reads per env step) is kept on the device (per output, the first step
    with a NaN) and read once, at the rollout's last step; a NaN raises a ValueError naming the outputs
    and steps, before anything is learnt from the rollout. That read also ends the runner's collection
    timer only once the GPU has finished the rollout. The runner then turns rsl-rl's per-step check off
    (``build_train_cfg``) and its logger keeps its episode statistics on the device too
    (``ProgressLogger``).

    Subclasses add loss terms through ``_extra_losses`` (AdaptPPO's Parseval and KL terms). One whose loss
    only the sync-free loop has sets ``requires_sync_free_update``: the flag is then always on and a
    configuration the loop cannot run is refused (ValueError) instead of falling back to rsl-rl's update.
    """

    requires_sync_free_update = False  # True in subclasses with ``_extra_losses`` (AdaptPPO)

    def __init__(
        self,
        *args,
        min_lr: float = 1e-5,
        max_lr: float = 1e-2,
        tf32: bool = True,
        sync_free_update: bool = True,
        fused_adam: bool = True,
        sync_free_collection: bool = True,
        cuda_graph_update: bool = False,
        **kwargs,
    ) -> None:
        self._lr_bounds = (min_lr, max_lr)
        self.sync_free_collection = sync_free_collection
        self._nan_names: list[str] = []  # what each entry of _nan_first stands for, set at the first step
        self._nan_first: torch.Tensor | None = None
        super().__init__(*args, **kwargs)
        # rsl-rl builds Adam with the raw learning rate and only then sets self.learning_rate (clamped):
        # start Adam at the clamped value too, so both update paths train at the same rate from step 1
        for group in self.optimizer.param_groups:
            group["lr"] = self.learning_rate
        if tf32 and torch.device(self.device).type == "cuda":
            torch.set_float32_matmul_precision("high")
        self.last_stats: dict[str, float] = {}
        self.fused_adam = fused_adam
        self.sync_free_update = sync_free_update or self.requires_sync_free_update
        if self.sync_free_update and (reason := self._sync_free_unsupported()):
            if self.requires_sync_free_update:
                raise ValueError(f"{type(self).__name__}: {reason}")
            warnings.warn(f"sync_free_update: {reason}; using rsl-rl's PPO.update", stacklevel=2)
            self.sync_free_update = False
        self._update_graph: UpdateGraph | None = None
        if cuda_graph_update:
            if reason := self._graph_unsupported():
                raise ValueError(f"cuda_graph_update: {reason}")
            self._update_graph = UpdateGraph(self)
        self._configure_optimizer()

    @property
    def learning_rate(self) -> float:
        """Current learning rate; the setter clamps it to the configured (min_lr, max_lr)."""
        return self._learning_rate

    @learning_rate.setter
    def learning_rate(self, value: float) -> None:
        self._learning_rate = min(max(float(value), self._lr_bounds[0]), self._lr_bounds[1])

    def _sync_free_unsupported(self) -> str | None:
        """Why ``_sync_free_update`` cannot replace rsl-rl's update here (None: it can)."""
        if self.rnd is not None:
            return "RND is not supported"
        if self.symmetry is not None:
            return "symmetry augmentation is not supported"
        if self.actor.is_recurrent or self.critic.is_recurrent:
            return "recurrent models are not supported"
        if not isinstance(self.optimizer, torch.optim.Adam):
            return f"optimizer {type(self.optimizer).__name__} is not supported (Adam only)"
        return None

    def _graph_unsupported(self) -> str | None:
        """Why the update cannot be captured as a CUDA graph here (None: it can); ``compile`` refuses
        torch_compile_mode on its own, since rsl-rl compiles after construction."""
        return "; ".join(graph_refusals(self.device, self.sync_free_update, None, self.is_multi_gpu)) or None

    def _graph_key(self) -> tuple:
        """The settings a captured update bakes in as constants (``UpdateGraph`` captures again when
        they change); subclasses with loss terms of their own add their coefficients."""
        return (self.clip_param, self.value_loss_coef, self.entropy_coef, self.max_grad_norm, self.desired_kl,
                self.schedule, self.use_clipped_value_loss, self.normalize_advantage_per_mini_batch,
                self.use_mixed_precision, self._lr_bounds, self.is_multi_gpu)  # fmt: skip

    def compile(self, mode: str | None = None) -> None:
        """rsl-rl's ``torch.compile`` of actor and critic; refused beside ``cuda_graph_update``."""
        if mode is not None and self._update_graph is not None:
            raise ValueError(f"cuda_graph_update: {EXCLUDES_COMPILE}")
        super().compile(mode)

    def _configure_optimizer(self) -> None:
        """Set Adam's ``fused`` / ``capturable`` flags for this update path and put each ``step`` counter
        where they want it (the device, or the CPU for plain Adam). Also run after ``load()``:
        ``load_state_dict`` restores whatever flags the checkpoint was saved with."""
        if not isinstance(self.optimizer, torch.optim.Adam):
            return
        cuda = torch.device(self.device).type == "cuda"
        fused = self.fused_adam or (self.sync_free_update and not cuda)  # capturable is CUDA-only
        # a captured Adam step must be capturable, fused or not (torch checks during capture)
        capturable = (self.sync_free_update and not fused) or self._update_graph is not None
        for group in self.optimizer.param_groups:
            group["fused"], group["capturable"] = (True if fused else None), capturable
            if fused:
                group["foreach"] = None  # fused and foreach are exclusive
            for p in group["params"]:
                step = self.optimizer.state.get(p, {}).get("step")
                want = p.device if (fused or capturable) else torch.device("cpu")
                if torch.is_tensor(step) and step.device != want:
                    self.optimizer.state[p]["step"] = step.to(device=want, dtype=torch.float32)
        if capturable:  # intended: a tensor LR without graph capture (torch warns once otherwise)
            self.optimizer._warned_capturable_if_run_uncaptured = True

    def load(self, loaded_dict: dict, load_cfg: dict | None, strict: bool) -> bool:
        """rsl-rl's ``load``, then this instance's Adam flags again (a checkpoint carries its own)."""
        load_iteration = super().load(loaded_dict, load_cfg, strict)
        self._configure_optimizer()
        return load_iteration

    def act(self, obs):
        """Sample actions for ``obs`` and store a copy of ``obs`` (the env refreshes its buffers in place)."""
        actions = super().act(obs)
        # rsl-rl keeps a reference to obs until process_env_step() copies it into storage, i.e. after
        # env.step(). An env that refreshes its observation buffers in place (TrackingEnv's Warp
        # kernels do) would otherwise have s_{t+1} stored in place of s_t.
        self.transition.observations = obs.clone()
        return actions

    def process_env_step(self, obs, rewards, dones, extras) -> None:
        """rsl-rl's ``process_env_step``; with ``sync_free_collection``, also the deferred NaN check."""
        if self.sync_free_collection:
            self._note_nan(obs, rewards, dones)
        super().process_env_step(obs, rewards, dones, extras)
        if self.sync_free_collection and self.storage.step == self.storage.num_transitions_per_env:
            self._raise_on_nan()  # the rollout's one read, before compute_returns and the update

    def _note_nan(self, obs, rewards: torch.Tensor, dones: torch.Tensor) -> None:
        """Note, for the policy's actions and per observation group, rewards and dones, the first step of
        this rollout at which it held a NaN (1-based; -1: none so far), on the device (no host read)."""
        outputs = {POLICY_ACTIONS: self.transition.actions,
                   **{f"observation group {k!r}": v for k, v in obs.items()}, "rewards": rewards,
                   "dones": dones}  # fmt: skip
        seen = torch.stack([torch.isnan(v).any() for v in outputs.values()])
        if self._nan_first is None or self._nan_names != list(outputs):
            with torch.inference_mode(False):  # a normal tensor: also usable outside the rollout
                self._nan_first = torch.full(seen.shape, -1, dtype=torch.long, device=seen.device)
            self._nan_names = list(outputs)
        step = self.storage.step + 1  # this step's number in the rollout, 1-based
        self._nan_first.masked_fill_(seen & (self._nan_first < 0), step)

    def _raise_on_nan(self) -> None:
        """Read the rollout's NaN record (once) and clear it; ValueError naming each output that held NaN
        and the first step at which it did. With several GPUs every rank learns of any rank's NaN (one
        all-reduce per rollout), so all of them stop together instead of the others waiting in the update."""
        if self._nan_first is None:
            return
        any_rank = (self._nan_first >= 0).to(torch.int32)
        if self.is_multi_gpu:
            torch.distributed.all_reduce(any_rank, op=torch.distributed.ReduceOp.MAX)
        first, any_rank = torch.stack([self._nan_first, any_rank.long()]).tolist()
        self._nan_first.fill_(-1)
        steps = self.storage.num_transitions_per_env
        record = zip(self._nan_names, first, any_rank, strict=True)
        where = {name: f"first at step {step} of {steps}" if step >= 0 else "on another GPU"
                 for name, step, hit in record if hit}  # fmt: skip
        found = []
        if POLICY_ACTIONS in where:
            found.append(f"the policy's actions held NaN ({where.pop(POLICY_ACTIONS)}): its weights or its "
                         "action std diverged")  # fmt: skip
        if where:
            cause = ("probably from those actions" if found
                     else "usually a bug in the environment's step() or reset()")  # fmt: skip
            found.append(f"the environment returned NaN values in its "
                         f"{', '.join(f'{name} ({at})' for name, at in where.items())}: {cause}")  # fmt: skip
        if found:
            raise ValueError("; ".join(found) + ". This rollout is not learnt from.")

    def update(self) -> dict[str, float]:
        """One PPO update (``update_path``); returns the loss dict and refreshes ``last_stats`` (rollout
        KL / gate statistics).
        """
        loss_dict = self.update_path()()
        self.last_stats = self.rollout_stats()
        return loss_dict

    def update_path(self) -> Callable[[], dict[str, float]]:
        """The update without ``rollout_stats``, by this instance's path: the CUDA graph
        (``cuda_graph_update``), the sync-free loop, or rsl-rl's ``PPO.update``."""
        if self._update_graph is not None:
            return self._graphed_update
        return self._sync_free_update if self.sync_free_update else functools.partial(PPO.update, self)

    def _sync_free_update(self) -> dict[str, float]:
        """rsl-rl 5.5.1 ``PPO.update`` (no RND / symmetry / recurrent models) without a host sync in the
        minibatch loop: same minibatches, forward passes, adaptive learning rate, losses, gradient
        clipping and Adam steps, in the same order, plus the ``_extra_losses`` of a subclass. The loss
        sums (float64, like rsl-rl's Python sums of ``.item()``) and the learning rate (float64, like
        rsl-rl's Python float) stay on the device and are read together once at the end.
        """
        lr = torch.full((), self.learning_rate, dtype=torch.float64, device=self.device)
        # What Adam reads: CUDA's fused / capturable kernels want float32; CPU Adam computes in double,
        # so there the float64 tensor itself (bit-identical to rsl-rl's Python float).
        lr_adam = lr if lr.device.type == "cpu" else lr.float()
        self._set_adam_lr(lr_adam)
        try:
            generator = self.storage.mini_batch_generator(self.num_mini_batches, self.num_learning_epochs)
            sums, once = self._minibatch_steps(generator, lr, lr_adam)
            return self._end_update(list(sums), list(once), torch.stack([*sums.values(), *once.values(), lr]))
        finally:
            self._set_adam_lr(self.learning_rate)  # a float again: state_dict / checkpoints as before

    def _graphed_update(self) -> dict[str, float]:
        """``_sync_free_update``'s loop replayed from a CUDA graph (``training/update_graph.py``)."""
        self._set_adam_lr(self._update_graph.lr_adam)  # the tensor the captured Adam steps read
        try:
            return self._end_update(*self._update_graph.run())
        finally:
            self._set_adam_lr(self.learning_rate)

    def _set_adam_lr(self, lr: float | torch.Tensor) -> None:
        for group in self.optimizer.param_groups:
            group["lr"] = lr

    def _minibatch_steps(
        self, batches, lr: torch.Tensor, lr_adam: torch.Tensor, autocast_cache: bool | None = None
    ) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
        """The update's minibatch loop over ``batches``: per minibatch the forward passes, the KL-adaptive
        step of ``lr`` (float64, in place; ``lr_adam``, what Adam reads, follows), the losses, backward,
        clipping and the Adam step. Returns the float64 sums over minibatches of the logged loss means
        and ``_extra_losses``' values logged as given, all on the device. ``autocast_cache``: autocast's
        weight cache (None: autocast's default); ``UpdateGraph`` turns it off, as torch advises for graph
        capture. That is the same math wherever no weight is cast twice in one minibatch (the MoE casts
        each once; AdaptPPO's Parseval term casts the residual's weights twice, and bf16 rounds the two
        paths' gradient sums differently, which is one reason adaptation never captures its update)."""
        sums: dict[str, torch.Tensor] = {}
        once: dict[str, torch.Tensor] = {}
        adaptive = self.desired_kl is not None and self.schedule == "adaptive"
        for minibatch, batch in enumerate(batches):
            if self.normalize_advantage_per_mini_batch:
                with torch.no_grad():
                    adv = batch.advantages
                    batch.advantages = (adv - adv.mean()) / (adv.std() + 1e-8)  # type: ignore
            with torch.amp.autocast(  # type: ignore
                device_type=torch.device(self.device).type,
                enabled=self.use_mixed_precision,
                dtype=torch.bfloat16,
                cache_enabled=autocast_cache,
            ):
                self.actor(
                    batch.observations,
                    masks=batch.masks,
                    hidden_state=batch.hidden_states[0],
                    stochastic_output=True,
                )
                actions_log_prob = self.actor.get_output_log_prob(batch.actions)  # type: ignore
                values = self.critic(
                    batch.observations, masks=batch.masks, hidden_state=batch.hidden_states[1]
                )
                distribution_params = self.actor.output_distribution_params
                entropy = self.actor.output_entropy

                if adaptive:
                    self._adapt_learning_rate_on_device(
                        batch.old_distribution_params, distribution_params, lr
                    )
                    if lr_adam is not lr:
                        lr_adam.copy_(lr)

                # Surrogate loss
                ratio = torch.exp(actions_log_prob - torch.squeeze(batch.old_actions_log_prob))  # type: ignore
                surrogate = -torch.squeeze(batch.advantages) * ratio  # type: ignore
                surrogate_clipped = -torch.squeeze(batch.advantages) * torch.clamp(  # type: ignore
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

                entropy_mean = entropy.mean()
                loss = surrogate_loss + self.value_loss_coef * value_loss - self.entropy_coef * entropy_mean
                logged = {"value": value_loss, "surrogate": surrogate_loss, "entropy": entropy_mean}
                extra_loss, extra_means, extra_once = self._extra_losses(minibatch, logged)
                if extra_loss is not None:
                    loss = loss + extra_loss

            self.optimizer.zero_grad()
            loss.backward()
            if self.is_multi_gpu:
                self.reduce_parameters()
            nn.utils.clip_grad_norm_(self.actor.parameters(), self.max_grad_norm)  # no sync
            nn.utils.clip_grad_norm_(self.critic.parameters(), self.max_grad_norm)
            self.optimizer.step()

            for key, term in {**logged, **extra_means}.items():
                term = term.detach().to(torch.float64)  # exact, as float() of rsl-rl's .item()
                sums[key] = sums[key] + term if key in sums else term
            once.update({key: term.detach().to(torch.float64) for key, term in extra_once.items()})
        return sums, once

    def _end_update(
        self, sum_keys: list[str], once_keys: list[str], values: torch.Tensor
    ) -> dict[str, float]:
        """After the minibatch loop: the normalisers learn the rollout, the update's one read (``values``:
        the sums of ``sum_keys``, the values of ``once_keys``, the learning rate last) and the storage is
        rewound. Returns the loss dict (sums as means over the minibatches)."""
        obs = self.storage.observations.flatten(0, 1)
        self.actor.update_normalization(obs)  # type: ignore
        self.critic.update_normalization(obs)  # type: ignore
        read = values.tolist()  # the read
        self.learning_rate = read.pop()
        self.storage.clear()
        num_updates = self.num_learning_epochs * self.num_mini_batches
        means = [val / num_updates for val in read[: len(sum_keys)]]
        return dict(zip([*sum_keys, *once_keys], means + read[len(sum_keys) :], strict=True))

    def _extra_losses(
        self, minibatch: int, ppo_losses: dict[str, torch.Tensor]
    ) -> tuple[torch.Tensor | None, dict[str, torch.Tensor], dict[str, torch.Tensor]]:
        """Hook of ``_sync_free_update`` for subclasses' loss terms; PPO has none.

        Called for every minibatch (``minibatch``: 0, 1, ... over all epochs) inside the autocast region,
        after the actor's and critic's forward passes and the PPO losses and before the backward pass;
        ``ppo_losses`` holds that minibatch's "value", "surrogate" and "entropy" (mean) tensors, graphs
        attached. Returns (a term added to the loss or None; 0-dim tensors logged in the loss dict as their
        mean over the update's minibatches, same keys every minibatch; 0-dim tensors logged as given,
        a later minibatch's value replacing an earlier one's). Everything stays on the device and is read
        in ``_sync_free_update``'s one read after the loop, so return tensors, never Python numbers.
        """
        return None, {}, {}

    def _adapt_learning_rate_on_device(
        self, old_params: tuple[torch.Tensor, ...], params: tuple[torch.Tensor, ...], lr: torch.Tensor
    ) -> None:
        """rsl-rl's KL-adaptive step on the float64 device tensor ``lr``, in place: ÷1.5 (floor 1e-5) if
        KL > 2·desired_kl, ×1.5 (cap 1e-2) if 0 < KL < desired_kl/2, each result clamped to
        [min_lr, max_lr] as the ``learning_rate`` setter does. Multi-GPU: KL averaged over ranks, rank 0
        decides and broadcasts (as float32, then clamped: what rsl-rl's ``lr_tensor.item()`` round trip does).
        """
        lo, hi = self._lr_bounds
        with torch.inference_mode():
            kl_mean = torch.mean(self.actor.get_kl_divergence(old_params, params))  # type: ignore
            if self.is_multi_gpu:
                torch.distributed.all_reduce(kl_mean, op=torch.distributed.ReduceOp.SUM)
                kl_mean /= self.gpu_world_size
            if self.gpu_global_rank == 0:
                lower = (lr / 1.5).clamp_(min=1e-5).clamp_(lo, hi)
                higher = (lr * 1.5).clamp_(max=1e-2).clamp_(lo, hi)
                too_low = (kl_mean < self.desired_kl / 2.0) & (kl_mean > 0.0)
                lr.copy_(
                    torch.where(kl_mean > self.desired_kl * 2.0, lower, torch.where(too_low, higher, lr))
                )
            if self.is_multi_gpu:
                lr32 = lr.float()
                torch.distributed.broadcast(lr32, src=0)
                lr.copy_(lr32.double().clamp_(lo, hi))

    @torch.no_grad()
    def rollout_stats(self, max_samples: int = 8192) -> dict[str, float]:
        """KL(old || new) of the policy over (a sample of) the rollout just learnt from, and gate stats
        (``gate_stat_tensors`` of a MoE actor / critic), read from the device together, once.

        ``storage.clear()`` only rewinds the cursor, so the rollout is still there after ``update()``.
        """
        st, actor = self.storage, self._raw_actor
        n = st.num_envs * st.num_transitions_per_env
        idx = torch.randperm(n, device=self.device)[:max_samples]
        obs = st.observations.flatten(0, 1)[idx]
        old = tuple(p.flatten(0, 1)[idx] for p in st.distribution_params)
        actor(obs, stochastic_output=True)
        stats = {"kl": actor.get_kl_divergence(old, actor.output_distribution_params).mean()}
        for name, model in (("actor", actor), ("critic", self._raw_critic)):
            if hasattr(model, "gate_stat_tensors"):
                stats.update({f"{name}_{k}": v for k, v in model.gate_stat_tensors(obs).items()})
        values = torch.stack([v.float() for v in stats.values()]).tolist()  # the one read
        return dict(zip(stats, values, strict=True))


class FastRunner(OnPolicyRunner):
    """OnPolicyRunner with the tqdm ``ProgressLogger`` and validated, atomic fast_warp checkpoints.

    ``run_config`` (the full JSON-able run config) and ``obs_layouts`` are stored in every checkpoint.
    """

    alg: FastPPO

    def __init__(
        self,
        env,
        train_cfg: dict,
        log_dir: str | None = None,
        device: str = "cpu",
        run_config: dict | None = None,
        obs_layouts: dict | None = None,
        verbose: bool = False,
    ) -> None:
        # before rsl-rl imports and calls its class_name strings; earlier versions' names upgraded
        train_cfg = allowed_config(train_cfg, "train_cfg")
        # rsl-rl prints both models' module trees (40-60 lines) while building them: only when asked.
        dump = io.StringIO()
        with contextlib.redirect_stdout(dump) if not verbose else contextlib.nullcontext():
            super().__init__(env, train_cfg, log_dir, device)
        self.run_config = run_config or {"train_cfg": train_cfg}
        self.obs_layouts = obs_layouts
        self.last_checkpoint: str | None = None
        self.stopped_by: int | None = None  # the signal that ended the last learn(), if one did
        self.logger = ProgressLogger(
            log_dir=log_dir, cfg=self.cfg, env_cfg=self.env.cfg, num_envs=self.env.num_envs,
            is_distributed=self.is_distributed, gpu_world_size=self.gpu_world_size,
            gpu_global_rank=self.gpu_global_rank, device=self.device, alg=self.alg,
        )  # fmt: skip

    def learn(
        self,
        num_learning_iterations: int,
        init_at_random_ep_len: bool = False,
        max_seconds: float | None = None,
    ) -> None:
        """rsl-rl's loop; ``max_seconds`` stops after the iteration that crosses the wall-clock budget
        and saves a checkpoint there (for fixed-length jobs such as one GPU call). SIGTERM or SIGINT
        does the same (``StopOnSignal``; not in multi-GPU runs, whose ranks must stop together):
        ``stopped_by`` then holds the signal's number."""
        start = time.time()
        self.logger.deadline = None if max_seconds is None else start + max_seconds
        stop = StopOnSignal(self.logger, enabled=not self.is_distributed)
        try:
            with stop:
                super().learn(num_learning_iterations, init_at_random_ep_len)
        except TimeBudgetReached:
            self.save(os.path.join(self.logger.log_dir, f"model_{self.current_learning_iteration}.pt"))
        finally:
            self.logger.close_bar()
            if self.logger.writer is not None:
                self.logger.writer.flush()  # rsl-rl never flushes a TensorBoard SummaryWriter
            self.stopped_by = stop.signum
        if self.logger.writer is not None:
            print(f"\n=== training summary ({time.time() - start:.1f} s wall) ===\n{self.logger.summary()}")
            print(f"checkpoint      {self.last_checkpoint}")

    def exit_if_stopped(self, hint: str, where: str = "") -> None:
        """After ``learn``: if a signal stopped it (its checkpoint is written), say so with ``hint`` (what
        to run next) on stderr and exit with the signal's code, 128 + its number."""
        if self.stopped_by is not None:
            name = signal.Signals(self.stopped_by).name
            print(f"stopped by {name}{where}: {hint}", file=sys.stderr)
            sys.exit(128 + self.stopped_by)

    def obs_dims(self) -> dict[str, int]:
        """Actor and critic observation widths and the action width."""
        a, c = self.alg.get_policy(), self.alg._raw_critic
        return {"actor": a.obs_dim, "critic": c.obs_dim, "actions": self.env.num_actions}

    def save(self, path: str, infos: dict | None = None) -> None:
        """Write an atomic checkpoint at ``path``: algorithm state, iteration, ``infos`` and the env state."""
        state = self.alg.save()
        state["iter"] = self.current_learning_iteration
        state["infos"] = infos
        if hasattr(self.env, "state_dict"):
            state["env_state"] = self.env.state_dict()  # the adaptive sampler's statistics
        ckpt.save_checkpoint(
            path, state, config=self.run_config, obs_layouts=self.obs_layouts, obs_dims=self.obs_dims()
        )
        self.last_checkpoint = path
        self.logger.save_model(path, self.current_learning_iteration)

    def load(
        self, path: str, load_cfg: dict | None = None, strict: bool = True, map_location: str | None = None
    ):
        """Validate (format, obs dims, joint order) then restore models, optimizer, LR, RNG and iteration.
        Training continues at the iteration after the saved one."""
        data = ckpt.load_checkpoint(
            path, expected_obs_dims=self.obs_dims(), map_location=map_location or self.device
        )
        if data.get("slim") and (load_cfg is None or load_cfg.get("optimizer")):
            load_cfg = {
                **(load_cfg or {"actor": True, "critic": True, "iteration": True}),
                "optimizer": False,
            }
            self._fresh_adam_at_saved_lr(data)
        if self.alg.load(data, load_cfg, strict):
            self.current_learning_iteration = data["iter"] + 1
        # A slim checkpoint is a warm start (possibly on other motions): its sampler state is not reused.
        if (
            data.get("env_state") is not None
            and not data.get("slim")
            and hasattr(self.env, "load_state_dict")
        ):
            self.env.load_state_dict(data["env_state"])
        ckpt.restore_rng(data)
        return data.get("infos")

    def _fresh_adam_at_saved_lr(self, data: dict) -> None:
        """No Adam moments (slim checkpoint, warm start): the fresh optimizer at the saved learning rate."""
        self.alg.learning_rate = data["optimizer_state_dict"]["param_groups"][0]["lr"]
        for group in self.alg.optimizer.param_groups:
            group["lr"] = self.alg.learning_rate

    def warm_start(self, data: dict) -> list[str]:
        """Start from the weights, normalisers and learning rate of a loaded checkpoint (fresh Adam, fresh
        sampler, the iteration after the saved one), carried onto this run's observation layouts: terms
        this run's layout drops are cut out of the input layers (``layout_transfer``), e.g. a ``full``
        base onto ``--env.actor_obs robot``. Returns the dropped terms as ``group.term`` names."""
        from fast_warp.training.layout_transfer import group_columns, layout_terms, transfer_state

        if self.obs_layouts is None:
            raise ValueError("this run records no observation layouts: cannot match terms by name")
        new = {group: layout_terms(layout) for group, layout in self.obs_layouts.items()}
        cols = group_columns(data.get("obs_layouts"), new)
        dropped = []
        for group, model in (("policy", self.alg._raw_actor), ("critic", self.alg._raw_critic)):
            old = layout_terms(data["obs_layouts"][group])
            key = "actor_state_dict" if group == "policy" else "critic_state_dict"
            state = transfer_state(data[key], model.state_dict(), cols[group], sum(s for _, s in old))
            model.load_state_dict(state, strict=True)  # copies onto the model's device
            dropped += [f"{group}.{n}" for n, _ in old if n not in {m for m, _ in new[group]}]
        self._fresh_adam_at_saved_lr(data)
        self.current_learning_iteration = data["iter"] + 1
        return dropped
