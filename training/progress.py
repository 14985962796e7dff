"""The training run's bookkeeping around rsl-rl's loop: a tqdm progress bar in place of rsl-rl's
console block, the episode statistics kept on the device for a rollout without host reads, the
wall-clock budget and the stop on SIGTERM/SIGINT (both end training after an iteration, with a
checkpoint)."""

from __future__ import annotations

import contextlib
import io
import os
import signal
import statistics
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

import torch
from rsl_rl.utils.logger import Logger
from tqdm import tqdm

from fast_warp.training.episode_stats import EpisodeStats

if TYPE_CHECKING:
    from fast_warp.training.ppo import FastPPO


class ProgressLogger(Logger):
    """rsl-rl's Logger (TensorBoard scalars incl. every extras["log"] key) with a tqdm bar instead of the
    per-iteration console block; the block goes to ``<log_dir>/train_log.txt`` instead.

    With the algorithm's ``sync_free_collection`` the env steps make no host read here either: the
    episode reward sums and lengths live in an ``EpisodeStats`` on the device, and each iteration's
    extras are reduced to one mean per key; both are read once per iteration, in ``log()``, into the
    buffers rsl-rl's ``log()`` reads (same values: tested against rsl-rl's own bookkeeping). With RND
    (intrinsic rewards; no fast_warp config uses it) the logger keeps rsl-rl's per-step bookkeeping.
    """

    def __init__(self, *args, alg: FastPPO, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.alg = alg
        sync_free = getattr(alg, "sync_free_collection", False) and getattr(alg, "rnd", None) is None
        self.episodes = EpisodeStats(self.num_envs, self.device) if sync_free else None
        self.bar: tqdm | None = None
        self.history: list[dict[str, float]] = []
        self.deadline: float | None = None  # wall-clock end of the run (time.time()), set by learn()
        # called with the iteration after each one is logged (outside the timed collection + update),
        # e.g. the adapter's periodic evaluation
        self.on_iteration: Callable[[int], None] | None = None

    def process_env_step(self, rewards, dones, extras, intrinsic_rewards=None) -> None:
        """rsl-rl's bookkeeping of one env step; sync-free: on the device."""
        if self.episodes is None:
            super().process_env_step(rewards, dones, extras, intrinsic_rewards)
        elif self.writer is not None:
            if "episode" in extras:
                self.ep_extras.append(extras["episode"])
            elif "log" in extras:
                self.ep_extras.append(extras["log"])
            self.episodes.add(rewards, dones)

    def _read_device_stats(self) -> None:
        """Sync-free collection: the iteration's extras as one mean per key (rsl-rl's mean over every
        value logged under the key) and the last finished episodes into rsl-rl's deques: two reads."""
        if self.episodes is None:
            return
        rewards, lengths = self.episodes.read()
        self.rewbuffer.clear()
        self.rewbuffer.extend(rewards)
        self.lenbuffer.clear()
        self.lenbuffer.extend(lengths)
        self.ep_extras = [reduce_extras(self.ep_extras, self.device)] if self.ep_extras else []

    def _success_rate(self) -> float | None:
        """The mean over the iteration's steps (and "success" keys) of each logged value's mean: one read."""
        vals = [
            torch.as_tensor(v, dtype=torch.float, device=self.device).mean()
            for ep in self.ep_extras
            for k, v in ep.items()
            if "success" in k.lower()
        ]
        return statistics.mean(torch.stack(vals).tolist()) if vals else None

    def log(
        self, it: int, start_it: int, total_it: int, collect_time: float, learn_time: float, **kwargs
    ) -> None:
        """Log one iteration to TensorBoard and the progress bar (rsl-rl's console dump is swallowed)."""
        if self.writer is None:  # no log folder: nothing to record, but the hook still runs
            if self.on_iteration is not None:
                self.on_iteration(it)
            return
        success = self._success_rate()  # before super().log() clears ep_extras (or they are reduced)
        self._read_device_stats()
        block = io.StringIO()
        with contextlib.redirect_stdout(block):
            super().log(it=it, start_it=start_it, total_it=total_it, collect_time=collect_time,
                        learn_time=learn_time, **kwargs)  # fmt: skip
        with open(os.path.join(self.log_dir, "train_log.txt"), "a") as f:
            f.write(block.getvalue())
        steps = self.cfg["num_steps_per_env"] * self.num_envs * self.gpu_world_size  # all ranks (1 if single)
        row = {
            "iteration": it,
            "steps_per_s": steps / (collect_time + learn_time),
            "collect_s": collect_time,
            "learn_s": learn_time,
            "lr": self.alg.learning_rate,
            **self.alg.last_stats,
        }
        if self.rewbuffer:
            row["reward"] = statistics.mean(self.rewbuffer)
            row["ep_len"] = statistics.mean(self.lenbuffer)
        if success is not None:
            row["success"] = success
        for k, v in self.alg.last_stats.items():
            self.writer.add_scalar("Policy/kl" if k == "kl" else f"MoE/{k}", v, it)
        self.history.append(row)
        if self.bar is None:
            self.bar = tqdm(total=total_it - start_it, desc="train", unit="it", dynamic_ncols=True)
        self.bar.set_postfix_str(self._postfix(row), refresh=False)
        self.bar.update(1)
        if self.on_iteration is not None:
            self.on_iteration(it)
        if self.deadline is not None and time.time() >= self.deadline:
            raise TimeBudgetReached

    @staticmethod
    def _postfix(row: dict[str, float]) -> str:
        parts = [f"it {row['iteration']}", f"{row['steps_per_s']:.0f} st/s"]
        if "reward" in row:
            parts += [f"rew {row['reward']:.2f}", f"len {row['ep_len']:.0f}"]
        if "success" in row:
            parts.append(f"succ {row['success']:.2f}")
        parts += [f"lr {row['lr']:.1e}", f"kl {row.get('kl', float('nan')):.4f}"]
        return " | ".join(parts)

    def close_bar(self) -> None:
        """Close the tqdm bar, if any (idempotent)."""
        if self.bar is not None:
            self.bar.close()
            self.bar = None

    def summary(self) -> str:
        """Multi-line plain-text summary of the logged iterations (throughput, reward, success, LR, KL)."""
        if not self.history:
            return "no iterations logged"
        first, last = self.history[0], self.history[-1]
        lines = [
            f"iterations      {first['iteration']} .. {last['iteration']} ({len(self.history)})",
            f"env steps       {self.tot_timesteps:,} in {self.tot_time:.1f} s "
            f"({self.tot_timesteps / max(self.tot_time, 1e-9):,.0f} steps/s)",
        ]
        steady = self.history[1:] or self.history  # the first iteration compiles and captures graphs
        which = "medians after the first" if len(self.history) > 1 else "the only iteration"
        lines.append(
            f"per iteration   collection {statistics.median(r['collect_s'] for r in steady):.3f} s + update "
            f"{statistics.median(r['learn_s'] for r in steady):.3f} s, "
            f"{statistics.median(r['steps_per_s'] for r in steady):,.0f} steps/s ({which})"
        )
        rewards = [r["reward"] for r in self.history if "reward" in r]
        if rewards:
            lines.append(f"mean reward     {rewards[0]:.3f} -> {rewards[-1]:.3f} (best {max(rewards):.3f})")
            lines.append(f"episode length  {last.get('ep_len', float('nan')):.1f}")
        if "success" in last:
            lines.append(f"success rate    {last['success']:.3f}")
        lines.append(f"learning rate   {last['lr']:.2e}, KL {last.get('kl', float('nan')):.4f}")
        if "actor_gate_entropy" in last:
            lines.append(f"actor gate H    {last['actor_gate_entropy']:.3f} nats")
        return "\n".join(lines)


def reduce_extras(ep_extras: list[dict], device: torch.device | str) -> dict[str, float]:
    """rsl-rl's reduction of a rollout's extras (for each key, the mean over every element logged under it,
    non-tensors as one element each), computed on the device and read back together."""
    keys = list(dict.fromkeys(k for ep in ep_extras for k in ep))
    means = []
    for key in keys:
        values = [torch.as_tensor(ep[key], dtype=torch.float, device=device).reshape(-1)
                  for ep in ep_extras if key in ep]  # fmt: skip
        means.append(torch.cat(values).mean())
    return dict(zip(keys, torch.stack(means).tolist(), strict=True)) if keys else {}


class TimeBudgetReached(Exception):
    """Raised by the logger after the iteration that crossed ``FastRunner.learn``'s time budget."""


class StopOnSignal:
    """While active, SIGTERM or SIGINT ends training after the current iteration, with a checkpoint.

    The handler only moves the logger's deadline to now, so the stop takes the ``max_seconds`` path
    (``TimeBudgetReached`` after the iteration is logged, then ``save``): a preempted or timed-out job
    keeps its progress for ``--resume``. A second signal gets the default behaviour (KeyboardInterrupt
    for SIGINT, exit 143 for SIGTERM) at once. Inactive off the main thread, where Python cannot install
    handlers, and without a log folder (nothing would be saved).
    """

    SIGNALS = (signal.SIGTERM, signal.SIGINT)

    def __init__(self, logger: ProgressLogger, enabled: bool = True) -> None:
        self.logger, self.enabled = logger, enabled
        self.signum: int | None = None  # the first signal received, if any
        self._previous: dict[int, object] = {}

    def _handle(self, signum: int, frame) -> None:
        if self.signum is not None:  # a second signal: stop now, the default way
            self._restore()
            if signum == signal.SIGINT:
                raise KeyboardInterrupt
            raise SystemExit(128 + signum)
        self.signum = signum
        self.logger.deadline = 0.0  # checked after each logged iteration

    def _restore(self) -> None:
        for s, h in self._previous.items():
            signal.signal(s, h)
        self._previous.clear()

    def __enter__(self) -> StopOnSignal:
        main_thread = threading.current_thread() is threading.main_thread()
        if self.enabled and main_thread and self.logger.log_dir is not None:
            self._previous = {s: signal.signal(s, self._handle) for s in self.SIGNALS}
        return self

    def __exit__(self, *exc) -> None:
        self._restore()
