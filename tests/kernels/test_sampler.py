"""Adaptive sampler: segmentation, update rule vs float64 NumPy, χ² on draws, concentration."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from fast_warp.kernels.sampler import AdaptiveSampler, SamplerConfig, segment_table

DEV = "cpu"
FPS = 50.0
# 3 s, 0.5 s (shorter than a segment), a single frame, 3.5 s, 1.2 s
CLIP_LENGTH = np.array([151, 26, 1, 176, 61])


def chi2_critical_999(dof: int) -> float:
    """Upper 0.001 quantile of χ²(dof), Wilson–Hilferty approximation (z_0.999 = 3.0902)."""
    h = 2.0 / (9.0 * dof)
    return dof * (1.0 - h + 3.090232 * np.sqrt(h)) ** 3


def _bool(x) -> wp.array:
    return wp.array(np.asarray(x, dtype=bool), dtype=wp.bool, device=DEV)


def _np_update(cfg, tab, state, seg_f, seg_v, mot_f, mot_e):
    """Float64 reference of one update: returns (seg_prob, mot_prob) and updates ``state``."""
    a, b = cfg.alpha, cfg.prior_count
    for k, w in (("sf", seg_f), ("sv", seg_v), ("mf", mot_f), ("me", mot_e)):
        state[k] = (1 - a) * state[k] + a * w
    seg_rate = (state["sf"] + b) / (state["sv"] + b)
    mot_rate = (state["mf"] + b) / (state["me"] + b)
    off = tab["seg_offset"]
    seg_p = np.empty_like(seg_rate)
    for m in range(len(off) - 1):
        r = seg_rate[off[m] : off[m + 1]]
        seg_p[off[m] : off[m + 1]] = (1 - cfg.segment_uniform) * r / r.sum() + cfg.segment_uniform / r.size
    M = len(mot_rate)
    mot_p = (1 - cfg.motion_uniform) * mot_rate / mot_rate.sum() + cfg.motion_uniform / M
    return seg_p, mot_p


def test_segment_table_lengths():
    tab = segment_table(CLIP_LENGTH, FPS, 1.0)
    np.testing.assert_array_equal(np.diff(tab["seg_offset"]), [3, 1, 1, 4, 2])
    np.testing.assert_allclose(tab["duration"], (CLIP_LENGTH - 1) / FPS)
    np.testing.assert_allclose(tab["seg_len"], [1, 1, 1, 0.5, 0, 1, 1, 1, 0.5, 1, 0.2], atol=1e-6)
    np.testing.assert_allclose(tab["seg_start"], [0, 1, 2, 0, 0, 0, 1, 2, 3, 0, 1], atol=1e-6)


def _random_episodes(rng, sampler, tab, n):
    """Random finished episodes (clip, end time, failed) consistent with the sampler's starts."""
    sampler.sample(_bool(np.ones(n)))
    clip = sampler.clip_id.numpy()
    start = sampler.start_time.numpy()
    dur = tab["duration"][clip]
    end = (start + rng.uniform(0, 1, n) * (dur - start)).astype(np.float32)
    failed = rng.uniform(size=n) < rng.uniform(size=len(CLIP_LENGTH))[clip]
    done = rng.uniform(size=n) < 0.8
    return done, failed, clip, end, start


def _np_counts(tab, done, failed, clip, end, start, seg_s):
    off = tab["seg_offset"]
    S, M = off[-1], len(off) - 1
    sf, sv, mf, me = np.zeros(S), np.zeros(S), np.zeros(M), np.zeros(M)
    for i in np.nonzero(done)[0]:
        m, n = clip[i], off[clip[i] + 1] - off[clip[i]]
        s1 = int(np.clip(np.floor(end[i] / seg_s), 0, n - 1))
        s0 = min(int(np.clip(np.floor(start[i] / seg_s), 0, n - 1)), s1)
        sv[off[m] + s0 : off[m] + s1 + 1] += 1
        me[m] += 1
        if failed[i]:
            sf[off[m] + s1] += 1
            mf[m] += 1
    return sf, sv, mf, me


def test_update_matches_numpy_and_draws_pass_chi2():
    rng = np.random.default_rng(1234)  # fixed: the χ² test has a fixed false-alarm rate of 0.001
    cfg = SamplerConfig(
        segment_s=1.0, alpha=0.3, prior_count=0.5, segment_uniform=0.15, motion_uniform=0.2, seed=7
    )
    n = 4000
    sampler = AdaptiveSampler(CLIP_LENGTH, FPS, n, cfg, DEV)
    tab = segment_table(CLIP_LENGTH, FPS, cfg.segment_s)
    state = {k: 0.0 for k in ("sf", "sv", "mf", "me")}
    for _ in range(3):
        done, failed, clip, end, start = _random_episodes(rng, sampler, tab, n)
        sampler.record(
            _bool(done), _bool(failed), wp.array(clip, dtype=int, device=DEV), wp.array(end, device=DEV)
        )
        counts = _np_counts(tab, done, failed, clip, end, start, cfg.segment_s)
        np.testing.assert_allclose(sampler.seg_visit_win.numpy(), counts[1])
        np.testing.assert_allclose(sampler.mot_fail_win.numpy(), counts[2])
        sampler.update()
        seg_p, mot_p = _np_update(cfg, tab, state, *counts)
        np.testing.assert_allclose(sampler.seg_prob.numpy(), seg_p, rtol=1e-5)
        np.testing.assert_allclose(sampler.mot_prob.numpy(), mot_p, rtol=1e-5)
    assert np.ptp(mot_p) > 0.02  # a non-trivial target

    # Many draws: joint (motion, segment) histogram against p_m · p_{s|m}.
    big = 20000
    draws = AdaptiveSampler(CLIP_LENGTH, FPS, big, cfg, DEV)
    for name in ("seg_prob", "seg_cdf", "mot_prob", "mot_cdf"):
        getattr(draws, name).assign(getattr(sampler, name))
    draws.sample(_bool(np.ones(big)))
    clip, t = draws.clip_id.numpy(), draws.start_time.numpy().astype(np.float64)
    off = tab["seg_offset"]
    nseg = np.diff(off)
    assert np.all(t >= 0) and np.all(t <= tab["duration"][clip] + 1e-6)
    seg = np.minimum(np.floor(t / cfg.segment_s).astype(int), nseg[clip] - 1)
    observed = np.bincount(off[clip] + seg, minlength=off[-1])
    expected = big * np.repeat(mot_p, nseg) * seg_p
    chi2 = ((observed - expected) ** 2 / expected).sum()
    assert chi2 < chi2_critical_999(off[-1] - 1), chi2
    # Start time uniform within its segment (full-length segments only), 10 bins.
    full = tab["seg_len"][off[clip] + seg] > 0.99
    frac = (t[full] - tab["seg_start"][off[clip] + seg][full]) / cfg.segment_s
    obs = np.bincount(np.minimum((frac * 10).astype(int), 9), minlength=10)
    exp = full.sum() / 10
    assert ((obs - exp) ** 2 / exp).sum() < chi2_critical_999(9)
    # Only masked worlds are written.
    mask = np.arange(big) % 3 == 0
    draws.clip_id.fill_(-5)
    draws.sample(_bool(mask))
    got = draws.clip_id.numpy()
    assert np.all(got[~mask] == -5) and np.all(got[mask] >= 0)


def _simulate(cfg, rounds, n=3000):
    """Episodes where motion 0 fails in segment 2 and all others run to the end of the motion."""
    sampler = AdaptiveSampler(CLIP_LENGTH, FPS, n, cfg, DEV)
    tab = segment_table(CLIP_LENGTH, FPS, cfg.segment_s)
    for _ in range(rounds):
        sampler.sample(_bool(np.ones(n)))
        clip, start = sampler.clip_id.numpy(), sampler.start_time.numpy()
        hard = (clip == 0) & (start < 3.0)
        end = np.where(hard, np.maximum(start, 2.5), tab["duration"][clip]).astype(np.float32)
        sampler.record(
            _bool(np.ones(n)), _bool(hard), wp.array(clip, dtype=int, device=DEV), wp.array(end, device=DEV)
        )
        for _ in range(cfg.update_every):
            sampler.step()
    return sampler


def test_concentrates_on_failing_segment_and_motion():
    cfg = SamplerConfig(segment_s=1.0, update_every=3, alpha=0.5, segment_uniform=0.1, motion_uniform=0.1)
    sampler = _simulate(cfg, rounds=6)
    seg_p, mot_p = sampler.seg_prob.numpy(), sampler.mot_prob.numpy()
    assert seg_p[2] > 0.6 and seg_p[2] == seg_p[:3].max()
    assert mot_p[0] > 0.5 and mot_p.argmax() == 0
    s = sampler.stats()
    assert int(s["top_motions"][0]) == 0 and s["motion_entropy"] < 0.9
    assert 0.0 < s["failure_rate"] < 1.0
    # Uniform ablation: same failures, distributions stay uniform.
    off = segment_table(CLIP_LENGTH, FPS, 1.0)["seg_offset"]
    uni = _simulate(SamplerConfig(segment_s=1.0, update_every=3, alpha=0.5, enabled=False), rounds=2)
    np.testing.assert_allclose(uni.mot_prob.numpy(), 1 / len(CLIP_LENGTH), rtol=1e-6)
    np.testing.assert_allclose(uni.seg_prob.numpy(), np.repeat(1 / np.diff(off), np.diff(off)), rtol=1e-6)
    assert uni.stats()["motion_entropy"] > 0.999


def test_short_motions_sample_inside_their_duration():
    cfg = SamplerConfig(segment_s=1.0)
    n = 2000
    sampler = AdaptiveSampler(CLIP_LENGTH, FPS, n, cfg, DEV)
    sampler.sample(_bool(np.ones(n)))
    clip, t = sampler.clip_id.numpy(), sampler.start_time.numpy()
    assert set(np.unique(clip)) == set(range(len(CLIP_LENGTH)))
    assert np.all(t[clip == 1] <= 0.5 + 1e-6) and t[clip == 1].max() > 0.4
    assert np.all(t[clip == 2] == 0.0)


def test_draw_counter_on_device():
    """sample() advances its device counter (graph-capturable launches): new draws each call, the
    same counter value reproduces a draw."""
    n = 1000
    sampler = AdaptiveSampler(CLIP_LENGTH, FPS, n, SamplerConfig(seed=2), DEV)
    mask = _bool(np.ones(n))
    out = []
    for _ in range(2):
        sampler.sample(mask)
        out.append(sampler.start_time.numpy().copy())
    assert int(sampler.draws.numpy()[0]) == 2 and not np.array_equal(out[0], out[1])
    sampler.draws.assign(np.array([0], np.int32))
    sampler.sample(mask)
    np.testing.assert_array_equal(sampler.start_time.numpy(), out[0])


def test_state_round_trip_resumes_the_same_draws():
    """--resume carries the smoothed statistics and the draw counter: a restored sampler draws exactly
    what the original draws next."""
    cfg = SamplerConfig(update_every=5)
    a = _simulate(cfg, rounds=4, n=500)
    b = AdaptiveSampler(CLIP_LENGTH, FPS, 500, cfg, DEV)
    b.load_state_dict(a.state_dict())
    for s in (a, b):
        s.sample(_bool(np.ones(500)))
    np.testing.assert_array_equal(a.clip_id.numpy(), b.clip_id.numpy())
    np.testing.assert_array_equal(a.start_time.numpy(), b.start_time.numpy())
    np.testing.assert_array_equal(a.seg_prob.numpy(), b.seg_prob.numpy())
    other = AdaptiveSampler(CLIP_LENGTH[:-1], FPS, 500, cfg, DEV)
    with pytest.raises(ValueError, match="same motions"):
        other.load_state_dict(a.state_dict())
