"""The sync-free rollout (``TrainConfig.sync_free_collection``, the default) makes no host read per env
step, trains and logs exactly what rsl-rl's per-step checks and bookkeeping do, and still stops on NaN."""

import math
from collections import deque
from dataclasses import replace

import pytest
import torch
from rsl_rl.utils.utils import check_nan

from fast_warp.training.episode_stats import EpisodeStats, ring_slots
from fast_warp.training.ppo import FastRunner, ModelConfig, build_train_cfg, reduce_extras, train_preset

from . import ToyEnv, ToyEnvConfig, one_torch_thread, spy_reads  # noqa: F401 (autouse fixture)

TINY = ModelConfig(num_experts=3, hidden_dims=(16, 8))
TIMING = {"steps_per_s", "collect_s", "learn_s"}


def _runner(tmp_path, sync_free: bool, env_cfg: ToyEnvConfig, **changes) -> FastRunner:
    torch.manual_seed(0)
    tc = replace(train_preset("cpu"), actor=TINY, critic=TINY, save_interval=1000,
                 sync_free_collection=sync_free, **changes)  # fmt: skip
    env = ToyEnv(env_cfg)
    return FastRunner(env, build_train_cfg(tc), log_dir=str(tmp_path), obs_layouts=env.obs_layouts)


def test_episode_stats_match_rsl_rl_deques():
    """Same deque contents, in order, as rsl-rl's bookkeeping; also when > capacity finish in one step."""
    gen = torch.Generator().manual_seed(0)
    n, cap = 300, 100
    stats = EpisodeStats(n, "cpu", capacity=cap)
    cur_r, cur_l = torch.zeros(n), torch.zeros(n)
    rew, lens = deque(maxlen=cap), deque(maxlen=cap)
    for step in range(60):
        rewards = torch.randn(n, generator=gen)
        p = 0.9 if step == 7 else 0.05  # step 7: ~270 episodes end at once
        dones = (torch.rand(n, generator=gen) < p).long()
        stats.add(rewards, dones)
        cur_r += rewards  # rsl-rl's Logger.process_env_step, line for line
        cur_l += 1
        ids = (dones > 0).nonzero(as_tuple=False)
        rew.extend(cur_r[ids][:, 0].cpu().numpy().tolist())
        lens.extend(cur_l[ids][:, 0].cpu().numpy().tolist())
        cur_r[ids] = 0
        cur_l[ids] = 0
        if step in (0, 3, 7, 8, 59):
            assert stats.read() == (list(rew), list(lens)), step
    assert len(rew) == cap


def test_ring_slots_never_share_a_slot():
    """On a GPU two writes to one slot land in no defined order, so no two finished worlds share one."""
    done = torch.ones(250, dtype=torch.bool)
    done[::7] = False
    slots = ring_slots(done, torch.tensor(37), 100)
    ring = slots[slots < 100]
    assert len(ring) == 100 and len(set(ring.tolist())) == 100
    assert (slots[~done] == 100).all()
    last = torch.nonzero(done).flatten()[-100:]  # the last 100 finished worlds, in order
    assert slots[last].tolist() == [(37 + k) % 100 for k in range(int(done.sum()) - 100, int(done.sum()))]


def test_episode_stats_before_any_episode_ends():
    stats = EpisodeStats(4, "cpu")
    stats.add(torch.ones(4), torch.zeros(4))
    assert stats.read() == ([], [])
    with pytest.raises(ValueError, match="capacity"):
        EpisodeStats(4, "cpu", capacity=0)


def test_reduce_extras_is_rsl_rl_mean_over_logged_values():
    extras = [{"a": torch.tensor(1.0), "b": torch.tensor([1.0, 3.0])}, {"a": torch.tensor(2.0)}, {"a": 6}]
    out = reduce_extras(extras, "cpu")
    assert out == {"a": pytest.approx(3.0), "b": pytest.approx(2.0)}
    assert reduce_extras([], "cpu") == {}


def test_rollout_step_makes_no_host_read(tmp_path, monkeypatch):
    """The algorithm's and logger's part of an env step (all but the rollout's last) reads nothing back;
    rsl-rl's path (check_nan and its logger) reads at every step. The env's own reads are not counted:
    the toy env is not the product env (TrackingEnv.step: tests/env/test_step_graph.py)."""
    reads = {}
    for sync_free in (True, False):
        runner = _runner(tmp_path / str(sync_free), sync_free, ToyEnvConfig(num_worlds=16, episode_length=2))
        runner.logger.init_logging_writer()
        alg, env = runner.alg, runner.env
        obs = env.get_observations()
        calls: list[str] = []
        with torch.inference_mode():
            for _ in range(3):  # one world-wide done at step 2
                with monkeypatch.context() as m:
                    calls = spy_reads(m) if not calls else calls
                    actions = alg.act(obs)
                obs, rewards, dones, extras = env.step(actions)
                with monkeypatch.context() as m:
                    new = spy_reads(m)
                    if runner.cfg["check_for_nan"]:
                        check_nan(obs, rewards, dones)
                    alg.process_env_step(obs, rewards, dones, extras)
                    runner.logger.process_env_step(rewards, dones, extras)
                calls += new
        reads[sync_free] = calls
        runner.logger.writer.close()
    assert reads[True] == [], reads[True]
    assert len(reads[False]) >= 3 * 4, reads[False]  # check_nan alone reads 4 times per step


def test_same_training_and_logs_as_rsl_rl_bookkeeping(tmp_path):
    """Bit-identical weights and identical logged rows (reward, length, success, losses) after several
    iterations, with more than 100 episodes ending in one step (160 worlds time out together)."""
    env_cfg = ToyEnvConfig(num_worlds=160, episode_length=5)
    runs = {}
    for sync_free in (True, False):
        runner = _runner(tmp_path / str(sync_free), sync_free, env_cfg, num_steps_per_env=6)
        assert runner.alg.sync_free_collection is sync_free
        assert runner.cfg["check_for_nan"] is not sync_free
        runner.learn(4)
        runs[sync_free] = runner
    new, ref = runs[True], runs[False]
    ref_actor = ref.alg.actor.state_dict()
    for k, a in new.alg.actor.state_dict().items():
        assert torch.equal(a, ref_actor[k]), k
    assert len(new.logger.history) == len(ref.logger.history) == 4
    for a, b in zip(new.logger.history, ref.logger.history, strict=True):
        assert {k: a[k] for k in a.keys() - TIMING} == {k: b[k] for k in b.keys() - TIMING}
    assert list(new.logger.rewbuffer) == list(ref.logger.rewbuffer) and len(ref.logger.rewbuffer) == 100
    assert "reward" in new.logger.history[-1] and "success" in new.logger.history[-1]
    log = {s: (tmp_path / str(s) / "train_log.txt").read_text() for s in (True, False)}
    for key in ("Episode_Reward/track:", "Metrics/success_rate:", "Mean reward:", "Mean episode length:"):
        lines = [[line for line in log[s].splitlines() if key in line] for s in (True, False)]
        assert lines[0] == lines[1] and lines[0], key


class NaNRewardEnv(ToyEnv):
    """Returns one NaN reward at env step ``nan_at`` (counted from 1)."""

    nan_at = 2

    def step(self, actions):
        obs, rewards, dones, extras = super().step(actions)
        self.steps = getattr(self, "steps", 0) + 1
        if self.steps == self.nan_at:
            rewards = rewards.clone()
            rewards[3] = math.nan
        return obs, rewards, dones, extras


def test_nan_stops_training_before_the_update(tmp_path):
    torch.manual_seed(0)
    tc = replace(train_preset("cpu"), actor=TINY, critic=TINY, num_steps_per_env=4)
    env = NaNRewardEnv(ToyEnvConfig(num_worlds=8))
    runner = FastRunner(env, build_train_cfg(tc), log_dir=str(tmp_path), obs_layouts=env.obs_layouts)
    before = {k: v.clone() for k, v in runner.alg.actor.state_dict().items()}
    with pytest.raises(ValueError, match=r"NaN values in its rewards during this rollout"):
        runner.learn(2)
    assert env.steps == 4  # found at the rollout's end (step 4), not at step 2, and before any update
    for k, v in runner.alg.actor.state_dict().items():
        assert torch.equal(v, before[k]), k
