"""Termination kernel vs a float64 NumPy reference, protocols, time-outs and NaN handling."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from fast_warp import robot
from fast_warp.kernels.reference import ReferenceState
from fast_warp.kernels.terminations import (
    REASON_BITS,
    TerminationChecker,
    TerminationConfig,
    TerminationInputs,
)

from .conftest import np_quat_rotate_inv, random_quats

DEV = "cpu"
NB = robot.NUM_BODIES
ROOT, A = robot.body_index(robot.ROOT_BODY), robot.body_index(robot.ANCHOR_BODY)
EE = robot.body_indices(robot.END_EFFECTOR_BODIES)


def _np_terminations(cfg, s, dt, max_len):
    g = np.array([0.0, 0.0, -1.0])
    p_root, p_ref = s["xpos"][:, ROOT + 1], s["ref_pos"][:, ROOT]
    gz_robot = np_quat_rotate_inv(s["xquat"][:, A + 1], np.broadcast_to(g, p_root.shape))[:, 2]
    gz_ref = np_quat_rotate_inv(s["ref_quat"][:, A], np.broadcast_to(g, p_root.shape))[:, 2]
    ee_err = np.abs(s["xpos"][:, EE + 1, 2] - s["ref_rel"][:, EE, 2]).max(1)
    checks = {
        "root_height": (np.abs(p_root[:, 2] - p_ref[:, 2]), cfg.root_height),
        "anchor_gravity": (np.abs(gz_ref - gz_robot), cfg.anchor_gravity),
        "ee_height": (ee_err, cfg.ee_height),
        "root_pos": (np.linalg.norm(p_root - p_ref, axis=1), cfg.root_pos),
    }
    bits = np.zeros(len(p_root), np.int64)
    for name, (err, thr) in checks.items():
        if thr is not None:
            bits |= np.where(err > thr, REASON_BITS[name], 0)
    finite = np.isfinite(s["qpos"]).all(1) & np.isfinite(s["qvel"]).all(1)
    bits = np.where(finite, bits, REASON_BITS["nonfinite"])
    failed = bits != 0
    end = s["time"].astype(np.float32) >= s["duration"].astype(np.float32) - 0.5 * dt
    t_out = (end if cfg.time_out_at_clip_end else False) | ((s["episode_length"] >= max_len) & (max_len > 0))
    return failed, t_out & ~failed, ~finite, bits


def _random_state(rng, n):
    s = dict(
        qpos=rng.normal(size=(n, 36)), qvel=rng.normal(size=(n, 35)),
        ref_pos=rng.normal(size=(n, NB, 3)), ref_quat=random_quats(rng, n * NB).reshape(n, NB, 4),
        ref_rel=rng.normal(size=(n, NB, 3)), clip_id=rng.integers(0, 3, size=n).astype(np.int32),
        clip_length=np.array([10, 51, 200], np.int32),
        episode_length=rng.integers(0, 60, size=n).astype(np.int32),
    )  # fmt: skip
    xpos = np.zeros((n, 31, 3))
    xpos[:, 1:] = s["ref_rel"] + rng.normal(size=(n, NB, 3)) * 0.15
    xpos[:, ROOT + 1] = s["ref_pos"][:, ROOT] + rng.normal(size=(n, 3)) * [1.2, 1.2, 0.2]
    s["xpos"] = xpos
    xquat = np.zeros((n, 31, 4))
    xquat[:, 1:] = random_quats(rng, n * NB).reshape(n, NB, 4)
    s["xquat"] = xquat
    dur = s["duration"] = (s["clip_length"][s["clip_id"]] - 1) / 50.0
    s["time"] = np.where(rng.random(n) < 0.3, dur, rng.uniform(0, 1, n) * dur)
    s["time"][2:4] = dur[2:4] - [0.009, 0.011]  # within / beyond half a step of the end
    s["qpos"][0, 5] = np.nan
    s["qvel"][1, 9] = np.inf
    return s


def _run(cfg, s, dt, max_len):
    n = len(s["qpos"])
    wa = lambda x, dt: wp.array(x, dtype=dt, device=DEV)  # noqa: E731
    ref = ReferenceState.zeros(n, DEV)
    ref.body_pos_w.assign(wa(s["ref_pos"], wp.vec3))
    ref.body_quat_w.assign(wa(s["ref_quat"], wp.quat))
    ref.body_pos_relative_w.assign(wa(s["ref_rel"], wp.vec3))
    tc = TerminationChecker(cfg, n, DEV, dt=dt, max_episode_length=max_len)
    robot_in = TerminationInputs(
        qpos=wa(s["qpos"], float), qvel=wa(s["qvel"], float), xpos=wa(s["xpos"], wp.vec3),
        xquat=wa(s["xquat"], wp.quat), time=wa(s["time"].astype(np.float32), float),
        clip_duration=wa(s["duration"].astype(np.float32), float),
        episode_length=wa(s["episode_length"], wp.int32),
    )  # fmt: skip
    tc.compute(robot_in, ref)
    return tc.terminated.numpy(), tc.time_out.numpy(), tc.nonfinite.numpy(), tc.reason.numpy()


@pytest.mark.parametrize("protocol", ["train", "base_comparison", "com_ablation"])
@pytest.mark.parametrize("max_len", [0, 40])
def test_terminations_match_numpy(rng, protocol, max_len):
    cfg = TerminationConfig.from_protocol(protocol)
    s = _random_state(rng, 64)
    got = _run(cfg, s, 0.02, max_len)
    ref = _np_terminations(cfg, s, 0.02, max_len)
    for name, a, b in zip(("terminated", "time_out", "nonfinite", "reason"), got, ref, strict=True):
        np.testing.assert_array_equal(a, b, err_msg=name)
    assert got[0][:2].all() and got[2][:2].all() and not got[1][:2].any()  # NaN / Inf worlds
    assert 0 < got[0].sum() < 64 and got[1].any()  # both outcomes occur


def test_protocols():
    train, base, abl = (
        TerminationConfig.from_protocol(p) for p in ("train", "base_comparison", "com_ablation")
    )
    assert (train.root_height, train.anchor_gravity, train.ee_height, train.root_pos) == (
        0.25,
        0.8,
        0.25,
        None,
    )
    assert (base.root_height, base.anchor_gravity, base.ee_height, base.root_pos) == (0.25, None, 0.25, 2.0)
    assert (abl.root_height, abl.anchor_gravity, abl.ee_height, abl.root_pos) == (0.25, None, 0.5, 1.5)
    base = TerminationConfig(root_height=0.3, ee_height=None)
    c = TerminationConfig.from_protocol("base_comparison", base=base)
    assert (c.root_height, c.anchor_gravity, c.ee_height, c.root_pos) == (0.3, None, None, 2.0)
    with pytest.raises(ValueError):
        TerminationConfig.from_protocol("nope")
