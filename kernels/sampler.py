"""Two-stage failure-driven adaptive sampling of reset states (motion, segment, start time).

Every motion m of duration D_m = (T_m − 1)/fps is cut into S_m = max(1, ⌈D_m / segment_s⌉)
segments (the last one may be shorter; a motion shorter than one segment has one). All segments
of all motions live in flat arrays, motion m owning ``seg_offset[m] : seg_offset[m + 1]``.

Statistics (kernel over finished worlds, atomics, no host sync): an episode of motion m that
started in segment s0 and ended in segment s1 *visits* s0..s1 and, if it failed, counts one failure
at s1. Every ``update_every`` env steps the window counts are folded into exponentially smoothed
counts (F ← (1−α)F + αf, V ← (1−α)V + αv) and turned into failure rates with an optimistic prior
(β pseudo-episodes that all failed): r = (F + β)/(V + β), so unvisited segments/motions look hard
and get explored. Distributions:

* segment, per motion: p_s = (1 − u_s)·r_s / Σ_{s∈m} r_s + u_s / S_m  (clip level)
* motion, global:      p_m = (1 − u_m)·R_m / Σ R_m + u_m / M, R_m = per-episode failure rate

Resets draw m, then s within m, by inverse CDF (binary search) and a start time uniform in s.
With ``enabled=False`` both distributions stay uniform (ablation); counts are still kept.

Graph capture: ``record`` and ``sample`` have fixed launch arguments (the draw counter is a device
array, ``draws``, advanced by a one-thread kernel before each sample), so they can live inside a
captured CUDA graph; ``step``/``update`` keep a host-side cadence and run eagerly between replays.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import warp as wp

from fast_warp.kernels.randomization import advance_counter, make_counter

if TYPE_CHECKING:  # torch only where tensors are made: SamplerConfig (a CLI's --help) stays light
    import torch

SAMPLER_SALT = 7919  # offsets the sampler's random stream from the observation-noise stream


@dataclass
class SamplerConfig:
    """Adaptive (failure-weighted) motion/segment sampling: segment length, update cadence, smoothing and
    priors.
    """

    segment_s: float = 1.0  # segment (clip) length, s
    update_every: int = 50  # env steps between distribution updates
    alpha: float = 0.1  # weight of the newest window in the smoothed counts
    prior_count: float = 1.0  # β: pseudo-episodes with failure, per segment and per motion
    segment_uniform: float = 0.1  # u_s: uniform share of each motion's segment distribution
    motion_uniform: float = 0.1  # u_m: uniform share of the motion distribution
    enabled: bool = True  # False: uniform motion and segment sampling (ablation)
    seed: int = 0


def segment_table(clip_length: np.ndarray, fps: float, segment_s: float) -> dict[str, np.ndarray]:
    """Host segmentation: ``seg_offset`` (M+1,), ``seg_start``/``seg_len`` (S,) s, ``duration`` (M,) s."""
    clip_length = np.asarray(clip_length, dtype=np.int64)
    if clip_length.ndim != 1 or clip_length.size == 0 or (clip_length < 1).any():
        raise ValueError("clip_length must be a non-empty 1-D array of frame counts >= 1")
    if segment_s <= 0:
        raise ValueError(f"segment_s must be positive, got {segment_s}")
    duration = (clip_length - 1) / float(fps)
    nseg = np.maximum(1, np.ceil(duration / segment_s - 1e-6).astype(np.int64))
    offset = np.concatenate([[0], np.cumsum(nseg)]).astype(np.int32)
    local = np.arange(offset[-1]) - np.repeat(offset[:-1], nseg)
    start = local * segment_s
    length = np.minimum(segment_s, np.repeat(duration, nseg) - start)
    return {
        "seg_offset": offset,
        "seg_start": start.astype(np.float32),
        "seg_len": np.maximum(length, 0.0).astype(np.float32),
        "duration": duration.astype(np.float32),
    }


@wp.func
def _segment_of(seg_offset: wp.array(dtype=int), segment_s: float, m: int, t: float) -> int:
    """Local segment index of time t (s) in motion m, clamped to the motion's segments."""
    n = seg_offset[m + 1] - seg_offset[m]
    return wp.clamp(int(wp.floor(t / segment_s)), 0, n - 1)


@wp.func
def _search(cdf: wp.array(dtype=float), lo: int, hi: int, u: float) -> int:
    """First k in [lo, hi) with cdf[k] > u (hi − 1 if none): inverse-CDF lookup."""
    a = lo
    b = hi - 1
    while a < b:
        mid = (a + b) // 2
        if cdf[mid] > u:
            b = mid
        else:
            a = mid + 1
    return a


@wp.kernel
def record_kernel(
    done: wp.array(dtype=wp.bool),
    failed: wp.array(dtype=wp.bool),
    clip_id: wp.array(dtype=int),
    motion_time: wp.array(dtype=float),
    world_clip: wp.array(dtype=int),
    world_start_seg: wp.array(dtype=int),
    seg_offset: wp.array(dtype=int),
    segment_s: float,
    seg_fail_win: wp.array(dtype=float),
    seg_visit_win: wp.array(dtype=float),
    mot_fail_win: wp.array(dtype=float),
    mot_ep_win: wp.array(dtype=float),
):
    """Per world with done: count visits s0..s1, a failure at s1 (if failed) and the episode."""
    i = wp.tid()
    if not done[i]:
        return
    m = clip_id[i]
    off = seg_offset[m]
    s1 = _segment_of(seg_offset, segment_s, m, motion_time[i])
    s0 = s1
    if world_clip[i] == m:
        s0 = wp.min(wp.max(world_start_seg[i], 0), s1)
    for s in range(s0, s1 + 1):
        wp.atomic_add(seg_visit_win, off + s, 1.0)
    wp.atomic_add(mot_ep_win, m, 1.0)
    if failed[i]:
        wp.atomic_add(seg_fail_win, off + s1, 1.0)
        wp.atomic_add(mot_fail_win, m, 1.0)


@wp.kernel
def update_segments_kernel(
    seg_offset: wp.array(dtype=int),
    alpha: float,
    prior: float,
    uniform: float,
    enabled: int,
    seg_fail_win: wp.array(dtype=float),
    seg_visit_win: wp.array(dtype=float),
    mot_fail_win: wp.array(dtype=float),
    mot_ep_win: wp.array(dtype=float),
    seg_fail: wp.array(dtype=float),
    seg_visit: wp.array(dtype=float),
    mot_fail: wp.array(dtype=float),
    mot_ep: wp.array(dtype=float),
    seg_rate: wp.array(dtype=float),
    mot_rate: wp.array(dtype=float),
    seg_prob: wp.array(dtype=float),
    seg_cdf: wp.array(dtype=float),
):
    """One motion per thread: smooth counts, clear windows, rebuild its segment distribution."""
    m = wp.tid()
    lo = seg_offset[m]
    hi = seg_offset[m + 1]
    total = wp.float32(0.0)
    for s in range(lo, hi):
        seg_fail[s] = (1.0 - alpha) * seg_fail[s] + alpha * seg_fail_win[s]
        seg_visit[s] = (1.0 - alpha) * seg_visit[s] + alpha * seg_visit_win[s]
        seg_fail_win[s] = 0.0
        seg_visit_win[s] = 0.0
        r = (seg_fail[s] + prior) / (seg_visit[s] + prior)
        seg_rate[s] = r
        total += r
    mot_fail[m] = (1.0 - alpha) * mot_fail[m] + alpha * mot_fail_win[m]
    mot_ep[m] = (1.0 - alpha) * mot_ep[m] + alpha * mot_ep_win[m]
    mot_fail_win[m] = 0.0
    mot_ep_win[m] = 0.0
    mot_rate[m] = (mot_fail[m] + prior) / (mot_ep[m] + prior)
    n = float(hi - lo)
    acc = wp.float32(0.0)
    for s in range(lo, hi):
        p = 1.0 / n
        if enabled != 0 and total > 0.0:
            p = (1.0 - uniform) * seg_rate[s] / total + uniform / n
        seg_prob[s] = p
        acc += p
        seg_cdf[s] = acc
    seg_cdf[hi - 1] = 1.0


@wp.kernel
def update_motions_kernel(
    uniform: float,
    enabled: int,
    mot_rate: wp.array(dtype=float),
    mot_prob: wp.array(dtype=float),
    mot_cdf: wp.array(dtype=float),
):
    """Single thread: global motion distribution and its CDF (float64 sums)."""
    nm = mot_rate.shape[0]
    total = wp.float64(0.0)
    for m in range(nm):
        total += wp.float64(mot_rate[m])
    acc = wp.float64(0.0)
    n = wp.float64(nm)
    u = wp.float64(uniform)
    for m in range(nm):
        p = wp.float64(1.0) / n
        if enabled != 0 and total > wp.float64(0.0):
            p = (wp.float64(1.0) - u) * wp.float64(mot_rate[m]) / total + u / n
        mot_prob[m] = float(p)
        acc += p
        mot_cdf[m] = float(acc)
    mot_cdf[nm - 1] = 1.0


@wp.kernel
def sample_kernel(
    mask: wp.array(dtype=wp.bool),
    seed: int,
    counter: wp.array(dtype=wp.int32),
    mot_cdf: wp.array(dtype=float),
    seg_cdf: wp.array(dtype=float),
    seg_offset: wp.array(dtype=int),
    seg_start: wp.array(dtype=float),
    seg_len: wp.array(dtype=float),
    world_clip: wp.array(dtype=int),
    world_start_seg: wp.array(dtype=int),
    clip_out: wp.array(dtype=int),
    time_out: wp.array(dtype=float),
):
    """Per world in mask: motion ~ p_m, segment ~ p_s|m, start time ~ U(segment) (s)."""
    i = wp.tid()
    if not mask[i]:
        return
    # Salted: the actor-noise stream uses rand_init(seed, step) and must not replay these draws.
    state = wp.rand_init(wp.randi(wp.rand_init(seed + SAMPLER_SALT, counter[0])), i)
    m = _search(mot_cdf, 0, mot_cdf.shape[0], wp.randf(state))
    lo = seg_offset[m]
    s = _search(seg_cdf, lo, seg_offset[m + 1], wp.randf(state))
    clip_out[i] = m
    time_out[i] = seg_start[s] + wp.randf(state) * seg_len[s]
    world_clip[i] = m
    world_start_seg[i] = s - lo


@wp.kernel
def assign_kernel(
    mask: wp.array(dtype=wp.bool),
    clip_id: wp.array(dtype=int),
    time: wp.array(dtype=float),
    seg_offset: wp.array(dtype=int),
    segment_s: float,
    world_clip: wp.array(dtype=int),
    world_start_seg: wp.array(dtype=int),
):
    """Record externally chosen episode starts (clip, time) so later failures count from there."""
    i = wp.tid()
    if not mask[i]:
        return
    m = clip_id[i]
    world_clip[i] = m
    world_start_seg[i] = _segment_of(seg_offset, segment_s, m, time[i])


class AdaptiveSampler:
    """Device-side adaptive sampler for ``num_worlds`` worlds over motions of ``clip_length`` frames."""

    def __init__(
        self,
        clip_length: np.ndarray,
        fps: float,
        num_worlds: int,
        cfg: SamplerConfig | None = None,
        device: str | wp.context.Device | None = None,
    ):
        self.cfg = cfg = cfg or SamplerConfig()
        self.device = wp.get_device(device)
        self.num_worlds = int(num_worlds)
        tab = segment_table(clip_length, fps, cfg.segment_s)
        self.num_motions = len(tab["duration"])
        self.num_segments = int(tab["seg_offset"][-1])
        self.seg_offset_np = tab["seg_offset"]
        d = self.device

        def zeros(n: int, dtype=float) -> wp.array:
            return wp.zeros(n, dtype=dtype, device=d)

        self.seg_offset = wp.array(tab["seg_offset"], dtype=int, device=d)
        self.seg_start = wp.array(tab["seg_start"], dtype=float, device=d)
        self.seg_len = wp.array(tab["seg_len"], dtype=float, device=d)
        self.duration = wp.array(tab["duration"], dtype=float, device=d)
        S, M, N = self.num_segments, self.num_motions, self.num_worlds
        self.seg_fail_win, self.seg_visit_win, self.seg_fail, self.seg_visit = (zeros(S) for _ in range(4))
        self.mot_fail_win, self.mot_ep_win, self.mot_fail, self.mot_ep = (zeros(M) for _ in range(4))
        self.seg_rate, self.seg_prob, self.seg_cdf = zeros(S), zeros(S), zeros(S)
        self.mot_rate, self.mot_prob, self.mot_cdf = zeros(M), zeros(M), zeros(M)
        self.world_clip = wp.full(N, -1, dtype=int, device=d)
        self.world_start_seg = zeros(N, int)
        self.clip_id = zeros(N, int)  # default outputs of sample()
        self.start_time = zeros(N)
        self._steps = 0  # host cadence of update() (step() runs outside any captured graph)
        self.draws = make_counter(d)  # device draw counter: sample() advances it, its kernel reads it
        # Called with the sampler at the start of every update(), before the window counts are folded in
        # (multi-GPU: fast_warp.distributed.SamplerSync sums them over ranks). None: local counts only.
        self.pre_update: Callable[[AdaptiveSampler], None] | None = None
        self.update()

    # ---------------------------------------------------------------------------- device ops
    def record(self, done: wp.array, failed: wp.array, clip_id: wp.array, motion_time: wp.array) -> None:
        """Count finished episodes (call before resetting them).

        ``done``/``failed`` (N,) bool, ``clip_id`` (N,) int32, ``motion_time`` (N,) float32 s at the end.
        """
        ins = [done, failed, clip_id, motion_time, self.world_clip, self.world_start_seg, self.seg_offset]
        outs = [self.seg_fail_win, self.seg_visit_win, self.mot_fail_win, self.mot_ep_win]
        wp.launch(
            record_kernel, dim=self.num_worlds, inputs=[*ins, float(self.cfg.segment_s)], outputs=outs,
            device=self.device,
        )  # fmt: skip

    def update(self) -> None:
        """Fold the window counts into the smoothed rates and rebuild both distributions."""
        if self.pre_update is not None:
            self.pre_update(self)
        c = self.cfg
        ins = [
            self.seg_offset,
            float(c.alpha),
            float(c.prior_count),
            float(c.segment_uniform),
            int(c.enabled),
        ]
        outs = [self.seg_fail_win, self.seg_visit_win, self.mot_fail_win, self.mot_ep_win, self.seg_fail,
                self.seg_visit, self.mot_fail, self.mot_ep, self.seg_rate, self.mot_rate, self.seg_prob,
                self.seg_cdf]  # fmt: skip
        wp.launch(update_segments_kernel, dim=self.num_motions, inputs=ins, outputs=outs, device=self.device)
        wp.launch(
            update_motions_kernel,
            dim=1,
            inputs=[float(c.motion_uniform), int(c.enabled), self.mot_rate],
            outputs=[self.mot_prob, self.mot_cdf],
            device=self.device,
        )

    # Smoothed statistics and the distributions built from them: what ``--resume`` must carry over.
    STATE_ARRAYS = ("seg_fail", "seg_visit", "mot_fail", "mot_ep", "seg_rate", "seg_prob", "seg_cdf",
                    "mot_rate", "mot_prob", "mot_cdf", "draws")  # fmt: skip

    def state_dict(self) -> dict:
        """CPU copies of the sampler's counts and distributions plus its step counter, for checkpoints."""
        state = {k: wp.to_torch(getattr(self, k)).detach().cpu().clone() for k in self.STATE_ARRAYS}
        state["steps"] = self._steps
        state["num_segments"], state["num_motions"] = self.num_segments, self.num_motions
        return state

    def load_state_dict(self, state: dict) -> None:
        """Restore statistics saved by ``state_dict`` for the same motions and segmentation."""
        shape = (state.get("num_segments"), state.get("num_motions"))
        if shape != (self.num_segments, self.num_motions):
            raise ValueError(
                f"sampler state is for {shape[1]} motions / {shape[0]} segments, this env has "
                f"{self.num_motions} / {self.num_segments}: resume with the same motions and segment_s"
            )
        for k in self.STATE_ARRAYS:
            wp.to_torch(getattr(self, k)).copy_(state[k])
        self._steps = int(state["steps"])

    def step(self) -> None:
        """Call once per env step; updates the distributions every ``update_every`` steps."""
        self._steps += 1
        if self._steps % max(1, self.cfg.update_every) == 0:
            self.update()

    def sample(
        self, mask: wp.array, clip_out: wp.array | None = None, time_out: wp.array | None = None
    ) -> None:
        """Draw (motion, start time) for worlds in ``mask`` (N,) bool into ``clip_out`` (N,) int32 and
        ``time_out`` (N,) float32 s (default: ``self.clip_id``/``self.start_time``); others untouched."""
        clip_out = self.clip_id if clip_out is None else clip_out
        time_out = self.start_time if time_out is None else time_out
        advance_counter(self.draws)
        ins = [mask, int(self.cfg.seed), self.draws, self.mot_cdf, self.seg_cdf,
               self.seg_offset, self.seg_start, self.seg_len]  # fmt: skip
        outs = [self.world_clip, self.world_start_seg, clip_out, time_out]
        wp.launch(sample_kernel, dim=self.num_worlds, inputs=ins, outputs=outs, device=self.device)

    def assign(self, mask: wp.array, clip_id: wp.array, motion_time: wp.array) -> None:
        """Episodes of masked worlds start at the given (clip, time) instead of a draw (evaluation)."""
        wp.launch(
            assign_kernel, dim=self.num_worlds,
            inputs=[mask, clip_id, motion_time, self.seg_offset, float(self.cfg.segment_s)],
            outputs=[self.world_clip, self.world_start_seg], device=self.device,
        )  # fmt: skip

    # ------------------------------------------------------------------------------- logging
    def stats(self, top_k: int = 5) -> dict[str, float | torch.Tensor]:
        """Small summary for logging (host sync: call at log time only)."""
        import torch

        pm = self.mot_prob.numpy().astype(np.float64)
        ps = self.seg_prob.numpy().astype(np.float64)
        rate = self.mot_rate.numpy()
        fail, eps = self.mot_fail.numpy().sum(), self.mot_ep.numpy().sum()
        M = self.num_motions
        h_m = -(pm * np.log(np.clip(pm, 1e-30, None))).sum()
        seg_h = []
        for m in range(M):
            p = ps[self.seg_offset_np[m] : self.seg_offset_np[m + 1]]
            if p.size > 1:
                seg_h.append(-(p * np.log(np.clip(p, 1e-30, None))).sum() / math.log(p.size))
        k = min(top_k, M)
        top = np.argsort(-rate, kind="stable")[:k]
        return {
            "motion_entropy": float(h_m / math.log(M)) if M > 1 else 1.0,
            "segment_entropy_mean": float(np.mean(seg_h)) if seg_h else 1.0,
            "motion_top1_prob": float(pm.max()),
            "segment_max_prob": float(ps.max()),
            "failure_rate": float(fail / eps) if eps > 0 else 0.0,
            "top_motions": torch.as_tensor(top.astype(np.int64)),
            "top_motion_failure_rate": torch.as_tensor(rate[top]),
        }
