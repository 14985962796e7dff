"""The sync-free rollout (``TrainConfig.sync_free_collection``, the default) makes no host read per env
step, trains and logs exactly what rsl-rl's per-step checks and bookkeeping do, and still stops on NaN."""

import math
from collections import deque
from dataclasses import replace

import pytest
import torch

from fast_warp.training.episode_stats import EpisodeStats, ring_slots
from fast_warp.training.ppo import FastRunner, ModelConfig, build_train_cfg, train_preset
from fast_warp.training.progress import reduce_extras

from . import SyncOpTrace, ToyEnv, ToyEnvConfig, one_torch_thread, spy_reads  # noqa: F401 (autouse fixture)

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


class RolloutDone(Exception):
    """Raised in place of compute_returns: ends ``learn`` right after its rollout."""


def _rollout_reads(runner: FastRunner, monkeypatch) -> list[str]:
    """The host reads of one rollout of ``runner.learn`` (rsl-rl's own loop), the toy env's own not
    counted (it is not the product env: TrackingEnv.step is tested in tests/env/test_step_graph.py)."""
    calls: list[str] = []
    env_step = runner.env.step

    def quiet_step(actions):
        n = len(calls)
        out = env_step(actions)
        del calls[n:]
        return out

    def stop(obs):
        raise RolloutDone

    monkeypatch.setattr(runner.env, "step", quiet_step)
    monkeypatch.setattr(runner.alg, "compute_returns", stop)
    with monkeypatch.context() as m:
        calls = spy_reads(m)
        with pytest.raises(RolloutDone):
            runner.learn(1)
    return calls


def test_rollout_makes_one_host_read(tmp_path, monkeypatch):
    """A whole rollout of the runner's loop reads back once (the NaN record, at its last step), whatever
    the episodes do (worlds finish at steps 2 and 4); rsl-rl's path reads at every step."""
    env_cfg = ToyEnvConfig(num_worlds=16, episode_length=2)
    new = _rollout_reads(_runner(tmp_path / "new", True, env_cfg, num_steps_per_env=5), monkeypatch)
    ref = _rollout_reads(_runner(tmp_path / "ref", False, env_cfg, num_steps_per_env=5), monkeypatch)
    assert new == ["tolist"], new
    assert ref.count("__bool__") == 5 * 4 and "nonzero" in ref and "cpu" in ref, ref  # check_nan: 4 a step


def _rollout_sync_ops(runner: FastRunner, steps: int) -> list[str]:
    """The host-syncing aten ops (``SyncOpTrace``) of a rollout's steps but its last (which reads the NaN
    record), in the training algorithm's and logger's parts; the toy env's own ops not counted."""
    alg, env, logger = runner.alg, runner.env, runner.logger
    logger.init_logging_writer()
    ops: list[str] = []
    obs = env.get_observations()
    with torch.inference_mode():
        for _ in range(steps):
            with SyncOpTrace() as trace:
                actions = alg.act(obs)
            ops += trace.ops
            obs, rewards, dones, extras = env.step(actions)
            with SyncOpTrace() as trace:
                alg.process_env_step(obs, rewards, dones, extras)
                logger.process_env_step(rewards, dones, extras)
            ops += trace.ops
    return ops


def test_rollout_steps_launch_no_host_syncing_op(tmp_path, monkeypatch):
    """Below Python: no op of a rollout step waits for the GPU inside (``torch.normal``'s std check, a
    data-dependent size, a bool mask). rsl-rl's Gaussian samples with ``torch.normal`` and is caught."""
    env_cfg = ToyEnvConfig(num_worlds=16, episode_length=2)
    runner = _runner(tmp_path / "new", True, env_cfg, num_steps_per_env=5)
    assert _rollout_sync_ops(runner, 4) == []
    from rsl_rl.modules.distribution import GaussianDistribution

    monkeypatch.setattr(runner.alg.actor.distribution, "sample",
                        GaussianDistribution.sample.__get__(runner.alg.actor.distribution))  # fmt: skip
    assert _rollout_sync_ops(runner, 1) == ["aten.normal.Tensor_Tensor"]


def test_sync_op_trace_flags_data_dependent_sizes_and_reads_only():
    """The tracer itself: a repeat count or mask read on the host is flagged, the same op with its output
    size given (no read) is not, and neither is plain arithmetic."""
    x, reps = torch.arange(4.0), torch.tensor([1, 2, 0, 1])
    with SyncOpTrace() as trace:
        x.repeat_interleave(reps)
        x[x > 1.0]
        torch.normal(x, x + 1.0)
    assert trace.ops == ["aten.repeat_interleave.Tensor", "aten.index.Tensor[bool mask]",
                         "aten.normal.Tensor_Tensor"], trace.ops  # fmt: skip
    with SyncOpTrace() as trace:
        x.repeat_interleave(reps, output_size=4)
        torch.repeat_interleave(reps, output_size=4)
        (x * 2.0 + 1.0).sum()
    assert trace.ops == [], trace.ops


class FailingToyEnv(ToyEnv):
    """The toy env with a per-world vector among its extras (logged as rsl-rl logs any tensor)."""

    def step(self, actions):
        err = (actions - self._target()).square().mean(-1)
        obs, rewards, dones, extras = super().step(actions)
        extras["log"]["Metrics/error_per_world"] = err
        return obs, rewards, dones, extras


def _scalars(folder) -> dict[str, list[float]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(folder)).Reload()
    return {tag: [e.value for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]
            if not tag.startswith("Perf/") and not tag.endswith("/time")}  # fmt: skip


def test_same_training_and_logs_as_rsl_rl_bookkeeping(tmp_path):
    """Bit-identical weights, logged rows (reward, length, success, losses) and TensorBoard scalars after
    several iterations: episodes that fail or time out at staggered steps (random initial lengths), a
    vector extra, and more than 100 episodes ending in one step (the first time-out of 160 worlds)."""
    runs = {}
    for sync_free in (True, False):
        torch.manual_seed(0)
        tc = replace(train_preset("cpu"), actor=TINY, critic=TINY, save_interval=1000, num_steps_per_env=6,
                     sync_free_collection=sync_free)  # fmt: skip
        env = FailingToyEnv(ToyEnvConfig(num_worlds=160, episode_length=5, fail_error=0.6))
        runner = FastRunner(env, build_train_cfg(tc), log_dir=str(tmp_path / str(sync_free)),
                            obs_layouts=env.obs_layouts)  # fmt: skip
        assert runner.alg.sync_free_collection is sync_free
        assert runner.cfg["check_for_nan"] is not sync_free
        runner.learn(3)
        runner.learn(2, init_at_random_ep_len=True)
        runs[sync_free] = runner
    new, ref = runs[True], runs[False]
    ref_actor = ref.alg.actor.state_dict()
    for k, a in new.alg.actor.state_dict().items():
        assert torch.equal(a, ref_actor[k]), k
    assert len(new.logger.history) == len(ref.logger.history) == 5
    for a, b in zip(new.logger.history, ref.logger.history, strict=True):
        assert {k: a[k] for k in a.keys() - TIMING} == {k: b[k] for k in b.keys() - TIMING}
    successes = [row["success"] for row in ref.logger.history]
    assert 0.0 < min(successes) < 1.0, successes  # failures and time-outs both
    assert list(new.logger.rewbuffer) == list(ref.logger.rewbuffer) and len(ref.logger.rewbuffer) == 100
    scalars = {s: _scalars(tmp_path / str(s)) for s in (True, False)}
    assert scalars[True] == scalars[False]
    for tag in ("Metrics/error_per_world", "Metrics/success_rate", "Train/mean_reward", "Loss/surrogate"):
        assert len(scalars[True][tag]) == 5, tag


class NaNToyEnv(ToyEnv):
    """Returns a NaN in ``what`` ("rewards" or the "policy" observations) at env step ``nan_at`` (from 1)."""

    def __init__(self, cfg, what: str, nan_at: int) -> None:
        super().__init__(cfg)
        self.what, self.nan_at, self.steps = what, nan_at, 0

    def step(self, actions):
        obs, rewards, dones, extras = super().step(actions)
        self.steps += 1
        if self.steps == self.nan_at:
            if self.what == "rewards":
                rewards = rewards.clone()
                rewards[3] = math.nan
            else:
                obs["policy"][5, 1] = math.nan
        return obs, rewards, dones, extras


@pytest.mark.parametrize(("what", "name"), [("rewards", "rewards"), ("policy", "observation group 'policy'")])
def test_nan_stops_training_before_the_update(tmp_path, what, name):
    torch.manual_seed(0)
    tc = replace(train_preset("cpu"), actor=TINY, critic=TINY, num_steps_per_env=4)
    env = NaNToyEnv(ToyEnvConfig(num_worlds=8), what, nan_at=2)
    runner = FastRunner(env, build_train_cfg(tc), log_dir=str(tmp_path), obs_layouts=env.obs_layouts)
    before = {k: v.clone() for k, v in runner.alg.actor.state_dict().items()}
    with pytest.raises(ValueError, match=rf"NaN values in its {name} \(first at step 2 of 4\)"):
        runner.learn(2)
    assert env.steps == 4  # found at the rollout's end, not at step 2, and before any update
    for k, v in runner.alg.actor.state_dict().items():
        assert torch.equal(v, before[k]), k
    assert (runner.alg._nan_first == -1).all()  # cleared for the next rollout
    obs = env.get_observations()  # the record is a normal tensor: usable outside inference mode too
    runner.alg.transition.actions = torch.zeros(8, env.num_actions)
    runner.alg._note_nan(obs, torch.zeros(8), torch.zeros(8))


def test_nan_actions_are_named_as_the_policys(tmp_path):
    """A diverged policy (NaN action std: torch.normal's check used to raise here) is named as the cause,
    before the env outputs its NaN actions lead to, and nothing is learnt from the rollout."""
    torch.manual_seed(0)
    tc = replace(train_preset("cpu"), actor=TINY, critic=TINY, num_steps_per_env=4)
    env = ToyEnv(ToyEnvConfig(num_worlds=8))
    runner = FastRunner(env, build_train_cfg(tc), log_dir=str(tmp_path), obs_layouts=env.obs_layouts)
    with torch.no_grad():
        runner.alg.actor.distribution.std_param[2] = math.nan
    before = {k: v.clone() for k, v in runner.alg.actor.state_dict().items()}
    policy = r"^the policy's actions held NaN \(first at step 1 of 4\): its weights or its action std"
    with pytest.raises(ValueError, match=policy + r" diverged; the environment returned NaN.*probably from"):
        runner.learn(1)
    for k, v in runner.alg.actor.state_dict().items():  # nothing learnt
        torch.testing.assert_close(v, before[k], rtol=0, atol=0, equal_nan=True, msg=k)


def test_adaptation_computes_with_this_versions_implementation():
    """A base trained with rsl-rl's per-step reads (or its update) does not make adaptation use them: the
    fields that choose an implementation of the same computation take this version's defaults."""
    from fast_warp.adapt import SAME_MATH_FIELDS, base_configs
    from fast_warp.training.config import TrainConfig

    defaults = TrainConfig()
    old = {f: not getattr(defaults, f) for f in SAME_MATH_FIELDS}  # e.g. a base trained as a CUDA graph
    data = {"config": {"train": {**old, "learning_rate": 3e-4}, "env": {}}}
    train, _ = base_configs(data, "cpu")
    assert {f: getattr(train, f) for f in SAME_MATH_FIELDS} == {f: getattr(defaults, f) for f in old}
    assert train.learning_rate == 3e-4  # what the base learnt with is kept


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA (torch's sync debug mode)")
def test_tracking_rollout_makes_no_cuda_sync_before_its_last_step(tmp_path):
    """On a GPU: TrackingEnv and the gpu preset's models through a rollout under torch's sync debug mode
    ("error" raises at any synchronising call), after a first rollout that compiles and captures."""
    from fast_warp.env import EnvConfig, TrackingEnv

    steps = 6
    env = TrackingEnv(EnvConfig(num_worlds=256, device="cuda:0"))
    tc = replace(train_preset("gpu"), num_steps_per_env=steps, save_interval=1000)
    runner = FastRunner(env, build_train_cfg(tc), log_dir=str(tmp_path), device="cuda:0",
                        obs_layouts=env.obs_layouts)  # fmt: skip
    runner.logger.init_logging_writer()
    alg, obs = runner.alg, env.get_observations()
    with torch.inference_mode():
        for rollout in range(2):
            for step in range(steps):
                checked = rollout == 1 and step < steps - 1  # the last step reads the NaN record
                torch.cuda.set_sync_debug_mode("error" if checked else 0)
                try:
                    actions = alg.act(obs)
                    obs, rewards, dones, extras = env.step(actions)
                    alg.process_env_step(obs, rewards, dones, extras)
                    runner.logger.process_env_step(rewards, dones, extras)
                finally:
                    torch.cuda.set_sync_debug_mode(0)
            alg.storage.clear()
