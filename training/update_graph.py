"""The PPO update as one CUDA graph (``train.cuda_graph_update``).

Each of the sync-free update's (``FastPPO._sync_free_update``) 20 minibatch steps launches some 300
kernels (twelve experts, actor and critic, forward, backward, clipping, Adam). Where those kernels are
short (bf16 at 4,096 worlds) the GPU waits on Python between them; in TF32 they keep it busy, and the
graph gains little (BENCHMARKS.md, 2026-12-25 fifth session). ``UpdateGraph`` captures
every epoch and minibatch of one update (forward passes, losses, backward, gradient clipping, the
KL-adaptive learning rate and the Adam steps) as one CUDA graph and replays it for each later update:
the same kernels on the same addresses, launched at once.

A replay is the same update only if everything it reads sits where the capture found it:
- **the rollout:** rsl-rl rebinds ``storage.advantages`` in ``compute_returns``, so before every replay
  the rollout is copied into static buffers (about 0.1 ms at 4,096 worlds); the shuffle is drawn outside
  the graph, by the same ``torch.randperm`` call as rsl-rl's minibatch generator, into a static index;
- **the learning rate:** a static device tensor, refilled from ``learning_rate`` before each replay;
- **module buffers:** rsl-rl's normaliser rebinds its ``_std`` after each update; the tensor the graph
  reads is refilled and bound back (``_rebind_buffers``);
- **what shapes the graph** (sizes, coefficients, precision, and the parameter and Adam-state tensors
  themselves) makes its key: when the key changes (a resume loads new Adam state) the graph is dropped.

The first update of a key runs eagerly on a side stream (as torch's capture recipe warms up), which makes
Adam's state outside any capture; the next update is captured, then replayed. Everything runs with the
algorithm's device current, which a capture on another device than the current one would otherwise miss.
"""

from __future__ import annotations

import contextlib
import weakref
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING

import torch
from rsl_rl.storage import RolloutStorage
from tensordict import TensorDict

if TYPE_CHECKING:
    from fast_warp.training.ppo import FastPPO

Capture = Callable[[Callable[[], None]], Callable[[], None]]  # records a body, returns its replay


EXCLUDES_COMPILE = "excludes train.torch_compile_mode (choose one)"


def graph_refusals(
    device: str | torch.device, sync_free_update: bool, torch_compile_mode: str | None, multi_gpu: bool
) -> list[str]:
    """Why the update cannot be one CUDA graph with these settings ([]: it can). The one set of rules
    that ``FastPPO``, ``fast_warp.train``'s early check and ``bench update`` apply."""
    bad = []
    try:
        cuda = torch.device(device).type == "cuda"
    except RuntimeError:  # not a device name at all ("gpu"): refused the same way
        cuda = False
    if not cuda:
        bad.append(f"needs a CUDA device, not {str(device)!r}")
    if not sync_free_update:
        bad.append("needs the sync-free update (train.sync_free_update true, Adam, no RND / symmetry / RNN)")
    if torch_compile_mode is not None:
        bad.append(EXCLUDES_COMPILE)
    if multi_gpu:
        bad.append("one GPU only (the gradient all-reduce is not captured), not several processes (torchrun)")
    return bad


def capture_cuda_graph(body: Callable[[], None]) -> Callable[[], None]:
    """Capture ``body`` (nothing runs) as a CUDA graph; returns the graph's replay."""
    graph = torch.cuda.CUDAGraph()
    with torch.cuda.graph(graph, capture_error_mode="thread_local"):
        body()
    return graph.replay


class UpdateGraph:
    """The minibatch loop of ``alg``'s sync-free update, captured once per key and replayed.

    ``run()`` does one update's loop and returns (loss keys summed over minibatches, keys logged as
    given, their float64 values followed by the learning rate), for ``FastPPO._end_update``.
    ``capture`` is swappable so that CPU tests can stand in a recorder for the CUDA graph.
    """

    def __init__(self, alg: FastPPO, capture: Capture = capture_cuda_graph) -> None:
        self.alg = weakref.proxy(alg)  # alg holds this graph: no reference cycle keeping both alive
        self._capture = capture
        self.captures = 0  # graphs captured so far (a changed key captures again)
        self.lr = torch.zeros((), dtype=torch.float64, device=alg.device)
        # what Adam reads: float32 for CUDA's fused / capturable kernels; the float64 tensor itself on
        # a CPU (whose Adam computes in double), as in the sync-free update
        self.lr_adam = self.lr if self.lr.device.type == "cpu" else torch.zeros((), device=alg.device)
        self._drop()

    def _drop(self) -> None:
        self._key: tuple | None = None
        self._replay: Callable[[], None] | None = None
        self._rollout: tuple[torch.Tensor, ...] = ()
        self._indices: torch.Tensor | None = None
        self._result: torch.Tensor | None = None
        self._keys: tuple[list[str], list[str]] = ([], [])
        self._bound: list[tuple[torch.nn.Module, str, torch.Tensor]] = []

    def _key_now(self) -> tuple:
        """Everything the captured kernels depend on but read from no tensor refilled before a replay."""
        alg, st = self.alg, self.alg.storage
        params = [p for group in alg.optimizer.param_groups for p in group["params"]]
        state = [t for p in params for t in alg.optimizer.state.get(p, {}).values() if torch.is_tensor(t)]
        sizes = (st.num_envs, st.num_transitions_per_env, alg.num_learning_epochs, alg.num_mini_batches)
        # Adam's settings but the learning rate (a tensor the graph reads), as captured
        adam = tuple(tuple(sorted((k, v) for k, v in group.items() if k not in ("params", "lr")))
                     for group in alg.optimizer.param_groups)  # fmt: skip
        tensors = tuple((t.data_ptr(), tuple(t.shape), t.dtype) for t in params + state)
        return sizes, alg._graph_key(), adam, tensors

    def _sources(self) -> tuple[torch.Tensor, ...]:
        """The rollout, flat over (step, world): observation groups (sorted), actions, values,
        advantages, returns, log-probabilities, distribution parameters."""
        st = self.alg.storage
        obs = st.observations
        groups = tuple(obs[k].flatten(0, 1) for k in sorted(obs.keys()))
        fields = (st.actions, st.values, st.advantages, st.returns, st.actions_log_prob)
        return groups + tuple(t.flatten(0, 1) for t in (*fields, *st.distribution_params))

    def _stage(self) -> None:
        """Before a run: the rollout into the static buffers, this update's shuffle, the learning rate,
        and the module buffers the graph reads bound back."""
        for dst, src in zip(self._rollout, self._sources(), strict=True):
            dst.copy_(src)
        n = self._indices.numel()  # type: ignore[union-attr]
        # rsl-rl's generator draws exactly this (one shuffle per update, reused by every epoch)
        self._indices.copy_(torch.randperm(n, requires_grad=False, device=self.alg.device))  # type: ignore[union-attr]
        self.lr.fill_(self.alg.learning_rate)
        self._rebind_buffers()

    def _module_buffers(self) -> list[tuple[torch.nn.Module, str, torch.Tensor]]:
        models = (self.alg.actor, self.alg.critic)
        return [(m, name, b) for model in models for m in model.modules() for name, b in m._buffers.items()
                if b is not None]  # fmt: skip

    def _rebind_buffers(self) -> None:
        for module, name, tensor in self._bound:
            current = module._buffers.get(name)
            if current is tensor:
                continue
            if current is None or current.shape != tensor.shape or current.dtype != tensor.dtype:
                raise RuntimeError(
                    f"cuda_graph_update: buffer {name!r} of {type(module).__name__} changed shape or type "
                    "since the update was captured"
                )
            tensor.copy_(current)
            module._buffers[name] = tensor

    def _minibatches(self) -> Iterator[RolloutStorage.Batch]:
        """rsl-rl's ``mini_batch_generator`` over the static buffers and the static shuffle."""
        alg, obs_keys = self.alg, sorted(self.alg.storage.observations.keys())
        n_obs = len(obs_keys)
        groups, rest = self._rollout[:n_obs], self._rollout[n_obs:]
        actions, values, advantages, returns, log_prob, *dist = rest
        mini = self._indices.numel() // alg.num_mini_batches  # type: ignore[union-attr]
        for _ in range(alg.num_learning_epochs):
            for i in range(alg.num_mini_batches):
                idx = self._indices[i * mini : (i + 1) * mini]  # type: ignore[index]
                obs = {k: g[idx] for k, g in zip(obs_keys, groups, strict=True)}
                yield RolloutStorage.Batch(
                    observations=TensorDict(obs, batch_size=[mini], device=idx.device),
                    actions=actions[idx],
                    values=values[idx],
                    advantages=advantages[idx],
                    returns=returns[idx],
                    old_actions_log_prob=log_prob[idx],
                    old_distribution_params=tuple(p[idx] for p in dist),
                )

    def _body(self) -> None:
        """The minibatch loop on the static tensors; its sums land in ``self._result``."""
        if self.lr_adam is not self.lr:
            self.lr_adam.copy_(self.lr)
        sums, once = self.alg._minibatch_steps(
            self._minibatches(), self.lr, self.lr_adam, autocast_cache=False
        )
        self._keys = (list(sums), list(once))
        values = torch.stack([*sums.values(), *once.values()])
        if self._result is None:
            self._result = values
        else:
            self._result.copy_(values)

    def _warm_up(self) -> None:
        """The eager run of a new key, on a side stream on CUDA (as torch's graph capture wants)."""
        if self.lr.device.type != "cuda":
            self._body()
            return
        side = torch.cuda.Stream(device=self.lr.device)
        side.wait_stream(torch.cuda.current_stream(self.lr.device))
        with torch.cuda.stream(side):
            self._body()
        torch.cuda.current_stream(self.lr.device).wait_stream(side)

    def _allocate(self) -> None:
        """Static buffers for a new key: the rollout's copy and the shuffle's index."""
        self._drop()
        self._rollout = tuple(torch.empty_like(t) for t in self._sources())
        st, alg = self.alg.storage, self.alg
        mini = st.num_envs * st.num_transitions_per_env // alg.num_mini_batches
        self._indices = torch.empty(alg.num_mini_batches * mini, dtype=torch.long, device=alg.device)

    def run(self) -> tuple[list[str], list[str], torch.Tensor]:
        """One update's minibatch loop: eager for a new key, captured at the second, replayed after."""
        device = self.lr.device
        with torch.cuda.device(device) if device.type == "cuda" else contextlib.nullcontext():
            return self._run()

    def _run(self) -> tuple[list[str], list[str], torch.Tensor]:
        if self._key_now() != self._key:
            self._allocate()
            self._stage()
            self._warm_up()
            self._key = self._key_now()  # with the Adam state the warm-up made
        else:
            self._stage()
            if self._replay is None:
                self._bound = self._module_buffers()  # the tensors the graph will read
                self._replay = self._capture(self._body)
                self.captures += 1
            self._replay()
        return (*self._keys, torch.cat([self._result, self.lr.view(1)]))  # type: ignore[list-item]
