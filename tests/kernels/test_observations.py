"""Actor/critic observation kernels against a float64 NumPy reference on random states."""

from __future__ import annotations

import json

import numpy as np
import pytest
import warp as wp

from fast_warp import robot
from fast_warp.kernels.observations import (
    ACTOR_LAYOUT,
    ACTOR_LAYOUTS,
    COM_TERMS,
    CRITIC_LAYOUT,
    ROBOT_ACTOR_LAYOUT,
    ObservationWriter,
    ObsInputs,
    ObsNoiseConfig,
    actor_layout,
    critic_layout,
    layout_dim,
    layout_slices,
    layout_to_json,
    match_actor_layout,
)
from fast_warp.kernels.randomization import advance_counter, make_counter

from .conftest import np_quat_to_matrix

DEV = "cpu"
N = 9


def _quats(rng, shape):
    q = rng.normal(size=shape + (4,))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _inv_rot(r, v):
    return np.einsum("...ji,...j->...i", r, v)


def _heading(r):
    """Rotation matrix of the yaw-only part of R (heading of the body x axis)."""
    yaw = np.arctan2(r[..., 1, 0], r[..., 0, 0])
    c, s = np.cos(yaw), np.sin(yaw)
    h = np.zeros(r.shape)
    h[..., 0, 0], h[..., 0, 1], h[..., 1, 0], h[..., 1, 1], h[..., 2, 2] = c, -s, s, c, 1.0
    return h


def _six(r):
    return r[..., :, :2].reshape(r.shape[:-2] + (6,))


def _random_state(rng):
    nb = robot.NUM_BODIES
    s = {
        "qpos": rng.normal(size=(N, 36)),
        "qvel": rng.normal(size=(N, 35)) * 2,
        "xpos": rng.normal(size=(N, nb + 1, 3)),
        "xquat": _quats(rng, (N, nb + 1)),
        "body_lin_vel": rng.normal(size=(N, nb + 1, 3)),
        "body_ang_vel": rng.normal(size=(N, nb + 1, 3)),
        "com": rng.normal(size=(N, 3)),
        "cop": rng.normal(size=(N, 3)),
        "contact": rng.integers(0, 2, size=(N, 2)).astype(float),
        "last_action": rng.normal(size=(N, 29)),
        "default_joint_pos": robot.DEFAULT_JOINT_POS + rng.uniform(-0.01, 0.01, size=(N, 29)),
        "ref_joint_pos": rng.normal(size=(N, 29)),
        "ref_joint_vel": rng.normal(size=(N, 29)),
        "ref_body_pos": rng.normal(size=(N, nb, 3)),
        "ref_body_quat": _quats(rng, (N, nb)),
        "ref_body_lin_vel": rng.normal(size=(N, nb, 3)),
        "ref_body_ang_vel": rng.normal(size=(N, nb, 3)),
        "ref_com": rng.normal(size=(N, 3)),
        "ref_cop": rng.normal(size=(N, 3)),
        "ref_contact": rng.integers(0, 2, size=(N, 2)).astype(float),
    }
    return s


def _to_warp(s):
    vec = {"xpos", "body_lin_vel", "body_ang_vel", "com", "cop", "ref_body_pos", "ref_body_lin_vel"}
    vec |= {"ref_body_ang_vel", "ref_com", "ref_cop"}
    out = {}
    for k, v in s.items():
        v = np.asarray(v, np.float32)
        if k in vec:
            out[k] = wp.array(v, dtype=wp.vec3, device=DEV)
        elif k.endswith("quat"):
            out[k] = wp.array(v, dtype=wp.quat, device=DEV)
        else:
            out[k] = wp.array(v, dtype=float, device=DEV)
    return ObsInputs(**out)


def _keypoint_diff(s, bodies):
    idx = robot.body_indices(bodies)
    ref_h = _heading(np_quat_to_matrix(s["ref_body_quat"][:, 0]))[:, None]
    rob_h = _heading(np_quat_to_matrix(s["xquat"][:, 1]))[:, None]
    ref = _inv_rot(ref_h, s["ref_body_pos"][:, idx] - s["ref_body_pos"][:, :1])
    rob = _inv_rot(rob_h, s["xpos"][:, idx + 1] - s["xpos"][:, 1:2])
    return (ref - rob).reshape(N, -1)


def _reference(s):
    """Expected term values (float64), by name."""
    r_root = np_quat_to_matrix(s["xquat"][:, 1])
    a = robot.body_index(robot.ANCHOR_BODY)
    r_anchor = np_quat_to_matrix(s["xquat"][:, a + 1])
    r_ref = np_quat_to_matrix(s["ref_body_quat"][:, 0])
    h_ref, h_root = _heading(r_ref), _heading(r_root)
    tb = robot.body_indices(robot.TRACKED_BODIES)
    r_bodies = np_quat_to_matrix(s["xquat"][:, tb + 1])
    e = {
        "base_lin_vel": _inv_rot(r_root, s["body_lin_vel"][:, 1]),
        "base_ang_vel": _inv_rot(r_root, s["body_ang_vel"][:, 1]),
        "anchor_pos": _inv_rot(r_anchor, s["ref_body_pos"][:, a] - s["xpos"][:, a + 1]),
        "anchor_ori": _six(np.swapaxes(r_anchor, -1, -2) @ np_quat_to_matrix(s["ref_body_quat"][:, a])),
        "projected_gravity": _inv_rot(r_root, np.array([0.0, 0.0, -1.0])),
        "joint_pos": s["qpos"][:, 7:] - s["default_joint_pos"],
        "joint_vel": s["qvel"][:, 6:],
        "last_action": s["last_action"],
        "ref_joint_pos": s["ref_joint_pos"],
        "ref_joint_vel": s["ref_joint_vel"],
        "keypoint_diff": _keypoint_diff(s, robot.ACTOR_KEYPOINT_BODIES),
        "ref_root_lin_vel": _inv_rot(r_ref, s["ref_body_lin_vel"][:, 0]),
        "ref_root_ang_vel": _inv_rot(r_ref, s["ref_body_ang_vel"][:, 0]),
        "ref_com": _inv_rot(h_ref, s["ref_com"] - s["ref_body_pos"][:, 0]),
        "ref_cop": _inv_rot(h_ref, s["ref_cop"] - s["ref_body_pos"][:, 0]),
        "contact": s["contact"],
        "com": _inv_rot(h_root, s["com"] - s["xpos"][:, 1]),
        "cop": _inv_rot(h_root, s["cop"] - s["xpos"][:, 1]),
        "body_pos": _inv_rot(r_root[:, None], s["xpos"][:, tb + 1] - s["xpos"][:, 1:2]).reshape(N, -1),
        "body_ori": _six(np.swapaxes(r_root, -1, -2)[:, None] @ r_bodies).reshape(N, -1),
        "keypoint_diff_all": _keypoint_diff(s, robot.TRACKED_BODIES),
        "ref_contact": s["ref_contact"],
    }
    return e


def test_layouts_are_consistent():
    assert layout_dim(ACTOR_LAYOUT) == 187
    assert layout_dim(CRITIC_LAYOUT) == 187 + 2 + 6 + 14 * 12 + 2
    assert CRITIC_LAYOUT[: len(ACTOR_LAYOUT)] == ACTOR_LAYOUT
    sl = layout_slices(CRITIC_LAYOUT)
    assert len(sl) == len(CRITIC_LAYOUT)  # unique names
    d = json.loads(layout_to_json(ACTOR_LAYOUT))
    assert d["dim"] == 187 and [t["name"] for t in d["terms"]] == [t.name for t in ACTOR_LAYOUT]
    assert d["terms"][5]["start"] == 18 and d["terms"][5]["size"] == 29


def test_robot_layout_drops_the_estimated_terms():
    names = [t.name for t in ROBOT_ACTOR_LAYOUT]
    assert layout_dim(ROBOT_ACTOR_LAYOUT) == 181 and "base_lin_vel" not in names and "anchor_pos" not in names
    assert names == [t.name for t in ACTOR_LAYOUT if t.name not in ("base_lin_vel", "anchor_pos")]
    with pytest.raises(ValueError, match="unknown actor observation layout"):
        actor_layout("sim")
    from typing import get_args, get_type_hints

    from fast_warp.env.config import EnvConfig

    assert set(get_args(get_type_hints(EnvConfig)["actor_obs"])) == set(ACTOR_LAYOUTS)  # CLI choices


def test_without_com_drops_exactly_the_com_terms():
    """The w.o. CoM ablation's layouts: every other term, in the same order; names match back."""
    for name in ACTOR_LAYOUTS:
        full, bare = actor_layout(name), actor_layout(name, com_obs=False)
        assert [t for t in full if t.name not in ("ref_com", "ref_cop")] == list(bare)
        assert layout_dim(full) - layout_dim(bare) == 6
        for com_obs in (True, False):
            terms = [(t.name, t.size) for t in actor_layout(name, com_obs)]
            assert match_actor_layout(terms) == (name, com_obs)
    assert [t for t in CRITIC_LAYOUT if t.name not in COM_TERMS] == list(critic_layout(False))
    assert layout_dim(critic_layout(False)) == layout_dim(CRITIC_LAYOUT) - 12
    assert match_actor_layout([(t.name, t.size) for t in CRITIC_LAYOUT]) is None


@pytest.mark.parametrize("com_obs", [True, False])
@pytest.mark.parametrize(
    "critic,actor_obs", [(False, "full"), (True, "full"), (False, "robot"), (True, "robot")]
)
def test_terms_match_numpy(critic, actor_obs, com_obs):
    rng = np.random.default_rng()
    s = _random_state(rng)
    writer = ObservationWriter(_to_warp(s), seed=3, actor_obs=actor_obs, com_obs=com_obs)
    # the critic stays privileged (full actor terms), with or without the CoM terms as the actor
    layout = critic_layout(com_obs) if critic else actor_layout(actor_obs, com_obs)
    out = wp.full((N, layout_dim(layout)), np.nan, dtype=float, device=DEV)
    if critic:
        writer.write_critic(out)
    else:
        writer.write_actor(out, step=0, noise=False)
    got = out.numpy().astype(np.float64)
    assert np.isfinite(got).all(), "some columns were not written"
    exp = _reference(s)
    for name, sl in layout_slices(layout).items():
        np.testing.assert_allclose(got[:, sl], exp[name].reshape(N, -1), rtol=1e-5, atol=2e-5, err_msg=name)


@pytest.mark.parametrize("actor_obs,com_obs", [("full", True), ("robot", True), ("full", False)])
def test_actor_noise_uniform_reproducible_and_per_step(actor_obs, com_obs):
    rng = np.random.default_rng()
    s = _random_state(rng)
    cfg = ObsNoiseConfig()
    writer = ObservationWriter(_to_warp(s), cfg, seed=11, actor_obs=actor_obs, com_obs=com_obs)
    layout = actor_layout(actor_obs, com_obs)
    d = layout_dim(layout)
    bufs = [wp.zeros((N, d), dtype=float, device=DEV) for _ in range(4)]
    step = make_counter(DEV, 5)  # the env's device step counter (graph-capturable launch)
    writer.write_actor(bufs[0], step, noise=False)
    writer.write_actor(bufs[1], step)
    writer.write_actor(bufs[2], step=5)  # a Python int selects the same stream
    advance_counter(step)
    writer.write_actor(bufs[3], step)
    extra = wp.zeros((N, d), dtype=float, device=DEV)
    writer.write_actor(extra, step=6)
    clean, a, b, c = (x.numpy().astype(np.float64) for x in bufs)
    np.testing.assert_array_equal(a, b)  # same step, same draw
    assert not np.allclose(a, c)  # next step (counter advanced on the device), new draw
    np.testing.assert_array_equal(c, extra.numpy())
    assert int(step.numpy()[0]) == 6
    scale = cfg.scale_vector(layout)
    noise = a - clean
    for t, sl in layout_slices(layout).items():
        amp = float(scale[sl][0])
        n = noise[:, sl]
        if amp == 0.0:
            np.testing.assert_array_equal(n, 0.0, err_msg=t)
        else:
            assert np.all(np.abs(n) <= amp * 1.0001 + 1e-5), t
    # Statistics of the joint-velocity noise (U[-0.5, 0.5]) over many worlds/columns and steps.
    sl = layout_slices(layout)["joint_vel"]
    draws = [noise[:, sl]]
    for k in range(20):
        writer.write_actor(bufs[3], step=100 + k)
        draws.append(bufs[3].numpy().astype(np.float64)[:, sl] - clean[:, sl])
    x = np.concatenate(draws).ravel() / cfg.joint_vel  # ~U[-1, 1]: mean 0, var 1/3
    assert abs(x.mean()) < 4 * np.sqrt(1 / 3 / x.size)
    assert abs(x.var() - 1 / 3) < 0.03
    # Different worlds get different noise.
    assert not np.allclose(x.reshape(-1, N, 29)[0, 0], x.reshape(-1, N, 29)[0, 1])


def test_shape_check():
    s = _random_state(np.random.default_rng(0))
    writer = ObservationWriter(_to_warp(s))
    with pytest.raises(ValueError):
        writer.write_critic(wp.zeros((N, layout_dim(ACTOR_LAYOUT)), dtype=float, device=DEV))
