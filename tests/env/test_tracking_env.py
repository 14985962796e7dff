"""TrackingEnv on Warp's CPU device: the rsl-rl contract, resets, layout, determinism, NaN handling."""

import numpy as np
import pytest
import torch

from fast_warp import robot
from fast_warp.env import EnvConfig, TrackingEnv
from fast_warp.kernels.observations import ACTOR_LAYOUT, CRITIC_LAYOUT, layout_dim, layout_slices
from fast_warp.motions.annotate import annotate
from fast_warp.motions.format import MotionFormatError
from fast_warp.motions.library import MotionLibrary

NUM_WORLDS = 8


def _clip(name: str, seconds: float, swing: float) -> object:
    t = np.arange(int(seconds * 50)) / 50.0
    root_pos = np.zeros((len(t), 3))
    root_pos[:, 2] = robot.DEFAULT_ROOT_HEIGHT
    root_quat = np.tile([1.0, 0.0, 0.0, 0.0], (len(t), 1))
    joints = np.tile(robot.DEFAULT_JOINT_POS, (len(t), 1))
    joints[:, robot.JOINT_NAMES.index("left_shoulder_pitch_joint")] += swing * np.sin(2 * np.pi * 0.5 * t)
    return annotate(root_pos, root_quat, joints, 50.0, name=name)


@pytest.fixture(scope="module")
def motion_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("motions")
    _clip("stand", 3.0, 0.0).save(d / "stand.npz")
    _clip("swing", 2.0, 0.4).save(d / "swing.npz")
    return d


def make_env(motion_dir, **kw) -> TrackingEnv:
    cfg = EnvConfig(num_worlds=NUM_WORLDS, device="cpu", motions=str(motion_dir), **kw)
    return TrackingEnv(cfg)


@pytest.fixture(scope="module")
def env(motion_dir):
    return make_env(motion_dir)


def test_vecenv_contract(env):
    obs = env.get_observations()
    assert obs["policy"].shape == (NUM_WORLDS, layout_dim(ACTOR_LAYOUT))
    assert obs["critic"].shape == (NUM_WORLDS, layout_dim(CRITIC_LAYOUT))
    assert env.num_actions == 29 and env.max_episode_length == 500
    assert set(env.obs_layouts) == {"policy", "critic"}


def test_random_actions_run_reset_and_log(env):
    gen = torch.Generator().manual_seed(0)
    total_dones, total_timeouts = 0, 0
    for _ in range(150):
        obs, rew, dones, extras = env.step(torch.randn(NUM_WORLDS, 29, generator=gen))
        assert torch.isfinite(obs["policy"]).all() and torch.isfinite(obs["critic"]).all()
        assert torch.isfinite(rew).all()
        total_dones += int(dones.sum())
        total_timeouts += int(extras["time_outs"].sum())
        # finished worlds restart their episode
        assert (env.episode_length_buf[dones] == 0).all()
    assert total_dones > 0, "random actions must make the G1 fall and the episodes reset"
    assert "Episode/success_rate" in extras["log"] and "Reward/joint_pos" in extras["log"]
    assert extras["time_outs"].dtype == torch.bool


def test_rewards_equal_sum_of_terms(env):
    _, rew, _, _ = env.step(torch.zeros(NUM_WORLDS, 29))
    import warp as wp

    terms = wp.to_torch(env.rewards.terms)
    torch.testing.assert_close(rew, terms.sum(1), atol=1e-6, rtol=1e-5)


def test_observation_layout_matches_state(env):
    """Joint-position and previous-action slices equal the simulator state they document."""
    actions = 0.1 * torch.ones(NUM_WORLDS, 29)
    obs, _, dones, _ = env.step(actions)
    sl = layout_slices(ACTOR_LAYOUT)
    critic = obs["critic"][~dones]
    q_rel = env.sim.joint_pos[~dones] - env.default_joint_pos[~dones]
    torch.testing.assert_close(critic[:, sl["joint_pos"]], q_rel, atol=1e-5, rtol=0)
    torch.testing.assert_close(critic[:, sl["last_action"]], actions[~dones], atol=1e-6, rtol=0)
    torch.testing.assert_close(critic[:, sl["ref_joint_pos"]], wp_torch(env.ref.joint_pos)[~dones])


def wp_torch(a):
    import warp as wp

    return wp.to_torch(a)


def test_zero_action_on_standing_reference_stays_up(motion_dir):
    """Zero action tracks a standing reference for 1 s (PD alone cannot hold the G1 longer:
    see tests/sim/test_batched_sim.py::test_default_pose_under_pd_stays_up)."""
    lib = MotionLibrary.from_files([motion_dir / "stand.npz"], "cpu")
    env = TrackingEnv(
        EnvConfig(num_worlds=4, device="cpu", motions=str(motion_dir), randomize=False, obs_noise=False), lib
    )
    for _ in range(50):
        _, _, dones, extras = env.step(torch.zeros(4, 29))
        assert not (dones & ~extras["time_outs"]).any(), "fell: a failure termination"
    assert (env.sim.qpos[:, 2] > 0.65).all()


def test_deterministic_under_seed(motion_dir):
    outs = []
    for _ in range(2):
        env = make_env(motion_dir, seed=3)
        gen = torch.Generator().manual_seed(1)
        for _ in range(20):
            obs, rew, dones, _ = env.step(0.5 * torch.randn(NUM_WORLDS, 29, generator=gen))
        outs.append((obs["policy"].clone(), rew.clone(), env.clip_id.clone()))
    torch.testing.assert_close(outs[0][0], outs[1][0], atol=0, rtol=0)
    torch.testing.assert_close(outs[0][1], outs[1][1], atol=0, rtol=0)
    assert torch.equal(outs[0][2], outs[1][2])


def test_diverging_world_is_reset_alone(motion_dir):
    a = make_env(motion_dir, seed=5, randomize=False, obs_noise=False)
    b = make_env(motion_dir, seed=5, randomize=False, obs_noise=False)
    for env in (a, b):
        for _ in range(3):
            env.step(torch.zeros(NUM_WORLDS, 29))
    a.sim.qvel[2, 10] = float("nan")  # world 2 of env a diverges
    obs_a, rew_a, dones_a, ex_a = a.step(torch.zeros(NUM_WORLDS, 29))
    obs_b, _, dones_b, _ = b.step(torch.zeros(NUM_WORLDS, 29))
    assert bool(dones_a[2]) and int(ex_a["log"]["Episode/nan_resets"]) == 1
    assert torch.isfinite(a.sim.qpos).all() and torch.isfinite(obs_a["policy"]).all()
    assert torch.isfinite(obs_a["critic"]).all(), "critic inputs (contacts, CoP) of the diverged world"
    assert torch.isfinite(rew_a).all() and float(rew_a[2]) < 0.0  # only the termination penalty
    assert torch.isfinite(a.term_sums).all()
    assert all(torch.isfinite(v).all() for v in ex_a["log"].values())
    others = torch.arange(NUM_WORLDS) != 2
    torch.testing.assert_close(a.sim.qpos[others], b.sim.qpos[others], atol=0, rtol=0)
    torch.testing.assert_close(obs_a["policy"][others], obs_b["policy"][others], atol=0, rtol=0)
    for _ in range(3):  # and it stays finite afterwards (no NaN·0 left in the episode sums)
        obs_a, rew_a, _, ex_a = a.step(torch.zeros(NUM_WORLDS, 29))
    assert torch.isfinite(a.term_sums).all() and torch.isfinite(obs_a["critic"]).all()


def test_bad_configurations(motion_dir, tmp_path):
    with pytest.raises(ValueError, match="empty"):
        make_env(tmp_path)
    with pytest.raises(MotionFormatError, match="does not exist"):
        make_env(tmp_path / "nope")
    with pytest.raises(ValueError, match="num_worlds"):
        TrackingEnv(EnvConfig(num_worlds=0, device="cpu", motions=str(motion_dir)))
    with pytest.raises(ValueError, match="protocol"):
        make_env(motion_dir, termination_protocol="bogus")
    env = make_env(motion_dir)
    with pytest.raises(ValueError, match="actions must have shape"):
        env.step(torch.zeros(NUM_WORLDS, 12))


def test_a_missing_motion_source_fails_before_the_simulator_is_built(tmp_path, monkeypatch):
    """The motions are read first: every CLI (train, eval, adapt) names a bad source in seconds, not
    after the simulator is built and its kernels compiled."""
    import fast_warp.env.tracking as tracking

    def no_sim(*_args, **_kwargs):
        raise AssertionError("the simulator was built before the motions were read")

    monkeypatch.setattr(tracking, "make_sim", no_sim)
    with pytest.raises(MotionFormatError, match="does not exist"):
        make_env(tmp_path / "nope")


def test_reset_to_clip_starts(env):
    clips = torch.arange(NUM_WORLDS) % env.motions.num_clips
    obs = env.reset_to(clips)
    assert torch.equal(env.clip_id.long(), clips) and (env.motion_time == 0).all()
    assert (env.episode_length_buf == 0).all() and torch.isfinite(obs["policy"]).all()
    # the pelvis starts on the reference pelvis (noise-free here only if randomize is off; bound loosely)
    ref_pelvis = wp_torch(env.ref.body_pos_w)[:, 0]
    assert (env.sim.qpos[:, :3] - ref_pelvis).norm(dim=1).max() < 0.2
    with pytest.raises(ValueError, match="clip_ids"):
        env.reset_to(torch.full((NUM_WORLDS,), 99))


def test_episode_length_buf_assignment_reaches_the_kernels(motion_dir):
    """rsl-rl's init_at_random_ep_len assigns a new tensor: the time-out must still see it."""
    env = make_env(motion_dir, episode_length_s=0.2)  # 10 steps
    env.episode_length_buf = torch.full((NUM_WORLDS,), 9, dtype=torch.int32)
    _, _, dones, extras = env.step(torch.zeros(NUM_WORLDS, 29))
    assert extras["time_outs"].all() and dones.all()


def test_randomisation_needs_per_world_model_fields(motion_dir):
    from fast_warp.sim.batched import SimConfig

    with pytest.raises(ValueError, match="per_world_model"):
        make_env(motion_dir, sim=SimConfig(per_world_model=False))


def test_nonfinite_actions_and_rewards_reset_the_world_once(motion_dir):
    env = make_env(motion_dir)
    env.reset()
    for _ in range(2):
        env.step(torch.zeros(NUM_WORLDS, 29))
    actions = torch.zeros(NUM_WORLDS, 29)
    actions[1, 3], actions[3, 0] = float("nan"), float("inf")
    obs, rew, dones, ex = env.step(actions)
    assert bool(dones[1]) and bool(dones[3]) and int(dones.sum()) == 2
    assert int(ex["log"]["Episode/nan_resets"]) == 2  # one per event
    assert torch.isfinite(env.sim.qpos).all() and torch.isfinite(obs["policy"]).all()
    assert torch.isfinite(rew).all() and torch.isfinite(env.actions).all()
    for _ in range(3):  # the reset worlds run on normally: counted once, not again
        _, rew, _, ex = env.step(torch.zeros(NUM_WORLDS, 29))
    assert int(ex["log"]["Episode/nan_resets"]) == 2 and torch.isfinite(rew).all()


def test_nonfinite_reward_resets_the_world(motion_dir, monkeypatch):
    env = make_env(motion_dir)
    env.reset()
    env.step(torch.zeros(NUM_WORLDS, 29))
    compute = env.rewards.compute

    def poisoned(*args):
        compute(*args)
        env._reward[0] = float("nan")  # e.g. a finite but absurd reference overflowing a reward term

    monkeypatch.setattr(env.rewards, "compute", poisoned)
    _, rew, dones, ex = env.step(torch.zeros(NUM_WORLDS, 29))
    assert bool(dones[0]) and torch.isfinite(rew).all() and float(rew[0]) < 0.0
    assert int(ex["log"]["Episode/nan_resets"]) == 1


def test_robot_side_actor_layout(env, motion_dir):
    """--env.actor_obs robot: the same state gives the full row without base_lin_vel/anchor_pos; the
    critic is unchanged (privileged) and the exported layout says 181 columns."""
    import json

    from fast_warp.kernels.observations import ROBOT_ACTOR_LAYOUT

    full = make_env(motion_dir, obs_noise=False)
    rob = make_env(motion_dir, obs_noise=False, actor_obs="robot")
    a, b = full.get_observations(), rob.get_observations()
    sl = layout_slices(ACTOR_LAYOUT)
    keep = torch.cat([torch.arange(sl[t.name].start, sl[t.name].stop) for t in ROBOT_ACTOR_LAYOUT])
    assert b["policy"].shape == (NUM_WORLDS, 181)
    torch.testing.assert_close(b["policy"], a["policy"][:, keep], rtol=0, atol=0)
    torch.testing.assert_close(b["critic"], a["critic"], rtol=0, atol=0)
    assert json.loads(rob.obs_layouts["policy"])["dim"] == 181


def test_without_com_drops_the_com_observations(motion_dir):
    """--env.com_aware false (the w.o. CoM ablation): the same state gives the CoM-aware rows without
    ref_com/ref_cop (actor) and com/cop (critic), as the paper's variant; its layouts say so."""
    import json

    from fast_warp.kernels.observations import COM_TERMS

    full = make_env(motion_dir, obs_noise=False)
    bare = make_env(motion_dir, obs_noise=False, com_aware=False)
    a, b = full.get_observations(), bare.get_observations()
    for group, layout in (("policy", ACTOR_LAYOUT), ("critic", CRITIC_LAYOUT)):
        sl = layout_slices(layout)
        keep = torch.cat(
            [torch.arange(sl[t.name].start, sl[t.name].stop) for t in layout if t.name not in COM_TERMS]
        )
        assert b[group].shape == (NUM_WORLDS, len(keep)) and len(keep) < layout_dim(layout)
        torch.testing.assert_close(b[group], a[group][:, keep], rtol=0, atol=0)
        names = [t["name"] for t in json.loads(bare.obs_layouts[group])["terms"]]
        assert not set(names) & set(COM_TERMS) and json.loads(bare.obs_layouts[group])["dim"] == len(keep)
    obs, *_ = bare.step(torch.zeros(NUM_WORLDS, 29))  # the narrower rows step, too
    assert torch.isfinite(obs["policy"]).all() and obs["critic"].shape[1] == layout_dim(CRITIC_LAYOUT) - 12
