"""Action-delay kernels against float64 NumPy: the held/new target per substep, the reset pose, the
per-world delay draw (range, mask, reproducibility), and the ms → substeps conversion."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from fast_warp.kernels.action_delay import ActionDelay, delay_substeps

N = 64


def _arr(x, dtype=float):
    return wp.array(np.asarray(x), dtype=dtype, device="cpu")


def test_delay_substeps_converts_and_refuses():
    assert delay_substeps((0.0, 20.0), 0.005, 4) == (0, 4)
    assert delay_substeps((5.0, 15.0), 0.005, 4) == (1, 3)
    assert delay_substeps((0.0, 0.0), 0.005, 4) == (0, 0)
    with pytest.raises(ValueError, match="not a multiple of the 5 ms timestep"):
        delay_substeps((0.0, 12.0), 0.005, 4)
    with pytest.raises(ValueError, match="one policy step"):
        delay_substeps((0.0, 25.0), 0.005, 4)
    with pytest.raises(ValueError, match="low <= high"):
        delay_substeps((10.0, 5.0), 0.005, 4)


def test_apply_is_held_target_before_the_delay_then_the_new_one(rng):
    delay = ActionDelay(wp.zeros((N, 29), dtype=float, device="cpu"), 0, 4, seed=3)
    d = rng.integers(0, 5, N).astype(np.int32)
    prev, new = rng.normal(size=(N, 29)), rng.normal(size=(N, 29))
    delay.delay, delay.target_prev, delay.target_new = _arr(d, wp.int32), _arr(prev), _arr(new)
    for k in range(4):
        delay.apply(k)
        expect = np.where((k < d)[:, None], prev, new)  # float64 reference
        np.testing.assert_allclose(delay.ctrl.numpy(), expect, rtol=0, atol=1e-6)
    delay.end_step()
    np.testing.assert_allclose(delay.target_prev.numpy(), new, rtol=0, atol=1e-6)


def test_reset_draws_masked_delays_in_range_and_holds_the_reset_pose(rng):
    dev = wp.get_device("cpu")
    mask = rng.random(N) < 0.5
    qpos = rng.normal(size=(N, 36))
    first = ActionDelay(wp.zeros((N, 29), dtype=float, device=dev), 1, 3, seed=11)
    held_before = rng.normal(size=(N, 29))
    first.target_prev = _arr(held_before)
    first.reset(_arr(mask, wp.bool), _arr(qpos))
    d = first.delay.numpy()
    assert set(np.unique(d[mask])) <= {1, 2, 3} and np.all(d[~mask] == 0)  # unmasked: untouched
    expect = np.where(mask[:, None], qpos[:, 7:36], held_before)
    np.testing.assert_allclose(first.target_prev.numpy(), expect, rtol=0, atol=1e-6)

    everyone = _arr(np.ones(4096, bool), wp.bool)
    draws = ActionDelay(wp.zeros((4096, 29), dtype=float, device=dev), 0, 4, seed=11)
    draws.reset(everyone, _arr(np.zeros((4096, 36))))
    a = draws.delay.numpy().copy()  # numpy() shares the CPU array's memory
    counts = np.bincount(a, minlength=5)
    assert len(counts) == 5 and np.all(np.abs(counts / 4096 - 0.2) < 0.03), counts  # uniform over 0..4
    draws.reset(everyone, _arr(np.zeros((4096, 36))))
    assert not np.array_equal(draws.delay.numpy(), a)  # a fresh draw per reset
    again = ActionDelay(wp.zeros((4096, 29), dtype=float, device=dev), 0, 4, seed=11)
    again.reset(everyone, _arr(np.zeros((4096, 36))))
    np.testing.assert_array_equal(again.delay.numpy(), a)  # reproducible from the seed
