"""Evaluation during adaptation: ``fast_warp.eval``'s batched evaluation of a motion set, built once
per set and run on every variant's policy, and the periodic probe behind the success-vs-iteration
curves (``--eval_interval``)."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import torch

    from fast_warp.env.config import EnvConfig
    from fast_warp.eval.metrics import MotionSetResult
    from fast_warp.motions.format import Motion
    from fast_warp.training.ppo import FastRunner


def eval_motions(spec: str, steps: int | None, motion_root: str | None = None) -> list[Motion]:
    """The motions of ``spec`` for the evaluation env; with ``steps``, every clip cut to its first
    ``steps`` policy steps (``steps + 1`` frames)."""
    from fast_warp.motions.format import ARRAY_FIELDS
    from fast_warp.motions.sets import load_motions

    motions = load_motions(spec, motion_root)
    if steps is None:
        return motions
    out = []
    for m in motions:
        n = min(m.num_frames, steps + 1)
        cut = dataclasses.replace(m, **{f: getattr(m, f)[:n] for f in ARRAY_FIELDS})
        cut.preprocessing = [*m.preprocessing, f"adapt: first {n} frames"]
        out.append(cut)
    return out


class MotionSetEvaluator:
    """``fast_warp.eval``'s batched evaluation of one motion set: one world per clip from its first frame,
    or per ``segment_s`` segment from its reference state (batches of at most ``max_worlds``), no
    randomisation or observation noise, the adaptive sampler off, ``protocol``'s terminations. The env is
    built once; every policy starts from the same states."""

    def __init__(
        self,
        base_cfg: EnvConfig,
        motions: list[Motion],
        label: str,
        protocol: str,
        max_worlds: int,
        segment_s: float | None = None,
        repeats: int = 1,
        noise_scale: float = 0.1,
    ):
        from fast_warp.env.tracking import TrackingEnv
        from fast_warp.eval.perturbed import copies_of, with_noise
        from fast_warp.eval.rollout_runner import eval_env_config, make_plan
        from fast_warp.motions.library import TARGET_FPS

        jobs = len(make_plan(np.array([m.num_frames for m in motions]), TARGET_FPS, segment_s).clip)
        cfg = eval_env_config(base_cfg, label, protocol, max(1, min(max_worlds, jobs)), base_cfg.device)
        self.env, self.label, self.protocol = TrackingEnv(cfg, motions), label, protocol
        self.segment_s, self.motions = segment_s, motions
        self.repeats, self.noise_scale = repeats, noise_scale
        self.copies_env = None
        if repeats > 1:  # the noisy copies, in their own env (observation noise on)
            worlds = max(1, min(max_worlds, repeats * jobs))
            copies_cfg = with_noise(dataclasses.replace(cfg, num_worlds=worlds), noise_scale)
            self.copies_env = TrackingEnv(copies_cfg, copies_of(motions, repeats))

    def __call__(self, policy: torch.nn.Module, method: str) -> MotionSetResult:
        from fast_warp.eval.metrics import summarize
        from fast_warp.eval.policies import TorchPolicy
        from fast_warp.eval.rollout_runner import evaluate_in_env

        bar = f"eval {method} on {self.label}"
        res = evaluate_in_env(TorchPolicy(policy, method), self.env, self.segment_s, progress=bar)
        return summarize(res.per_motion, res.names, res.frames_total, method, self.label, self.protocol)

    def perturbed(self, policy: torch.nn.Module, method: str, succ_noise_free: float) -> dict | None:
        """The noisy copies' outcome (``fast_warp.eval.perturbed.copies_summary``); None without copies.
        The noise stream restarts with every batch of worlds, so every policy meets the same draws at the
        same step of the same copy."""
        from fast_warp.eval.perturbed import copies_summary
        from fast_warp.eval.policies import TorchPolicy
        from fast_warp.eval.rollout_runner import evaluate_in_env

        if self.copies_env is None:
            return None
        bar = f"eval {method} on {self.label}, {self.repeats} noisy copies"
        counter = self.copies_env.step_counter
        res = evaluate_in_env(TorchPolicy(policy, method), self.copies_env, self.segment_s, progress=bar,
                              before_batch=lambda: counter.zero_())  # fmt: skip
        return copies_summary(res.per_motion, self.motions, self.repeats, self.noise_scale, succ_noise_free)


def result_line(r: MotionSetResult) -> str:
    m = r.mean
    return (
        f"Succ {r.succ:6.2f} %  E_mpjpe {m['mpjpe']:.3f}  E_mpkpe {m['mpkpe']:.3f}  E_vel {m['vel']:.3f}  "
        f"Slip {m['slip']:.3f}  E_mpd {m['mpd']:.3f}  frames {r.frames_tracked}/{r.frames_total}"
    )


def periodic_eval(
    evaluate: MotionSetEvaluator,
    interval: int,
    budget: int,
    name: str,
    curve: list[dict],
    start: MotionSetResult | None = None,
) -> Callable[[FastRunner, int], None]:
    """An ``adapt_variant`` hook that evaluates the policy on ``evaluate``'s set before training (k = 0)
    and after every ``interval``-th iteration before the last (the final evaluation is the row's own),
    appending {iteration, succ, frames, mpjpe, seconds} to ``curve`` and logging ``Eval/target_success``
    at step k. The torch RNG is saved and restored around it (the evaluation draws none today; this keeps
    it so), so the run trains exactly as it would without the probes. ``start``, when given, is the
    k = 0 point, not re-evaluated: a residual variant (last layer zero) and finetune (the base's weights)
    start as exactly the base, whose evaluation the comparison already has."""
    import torch

    def probe(runner: FastRunner, k: int) -> None:
        if k % interval or k >= budget:
            return
        if k == 0 and start is not None:
            curve.append(curve_point(0, start) | {"seconds": 0.0})
            if runner.logger.writer is not None:
                runner.logger.writer.add_scalar("Eval/target_success", start.succ, 0)
            return
        t0 = time.time()
        rng = torch.get_rng_state(), torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None
        policy = runner.alg.get_policy()
        try:
            res = evaluate(policy.eval(), f"{name} @{k}")
        finally:
            runner.alg.train_mode()
            torch.set_rng_state(rng[0])
            if rng[1] is not None:
                torch.cuda.set_rng_state_all(rng[1])
        curve.append(curve_point(k, res) | {"seconds": time.time() - t0})
        if runner.logger.writer is not None:
            runner.logger.writer.add_scalar("Eval/target_success", res.succ, k)

    return probe


def curve_point(iteration: int, res: MotionSetResult) -> dict:
    """One point of a success-vs-iteration curve."""
    return {
        "iteration": iteration,
        "succ": res.succ,
        "frames": res.frames_tracked,
        "mpjpe": res.mean["mpjpe"],
    }
