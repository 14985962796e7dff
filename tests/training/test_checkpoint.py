import subprocess
import sys
import textwrap
from dataclasses import replace

import pytest
import torch

from fast_warp import robot
from fast_warp.training import checkpoint as ckpt
from fast_warp.training.ppo import FastRunner, ModelConfig, build_train_cfg, train_preset

from . import ToyEnv, ToyEnvConfig, one_torch_thread  # noqa: F401 (autouse fixture)

TINY = ModelConfig(num_experts=3, hidden_dims=(16, 8))


def _runner(seed: int, obs_dim: int = 8, log_dir=None) -> FastRunner:
    torch.manual_seed(seed)
    env = ToyEnv(ToyEnvConfig(num_worlds=16, obs_dim=obs_dim))
    cfg = build_train_cfg(replace(train_preset("cpu"), actor=TINY, critic=TINY, save_interval=100))
    return FastRunner(env, cfg, log_dir=log_dir, run_config={"name": "t"}, obs_layouts=env.obs_layouts)


def _state(seed: int = 0) -> dict:
    return {"actor_state_dict": {"w": torch.full((3,), float(seed))}, "critic_state_dict": {},
            "optimizer_state_dict": {}, "iter": seed, "infos": None}  # fmt: skip


def _save(path, seed: int = 0):
    return ckpt.save_checkpoint(path, _state(seed), config={"a": 1}, obs_layouts=None, obs_dims={"actor": 8})


def test_contents_and_validation(tmp_path):
    p = _save(tmp_path / "m.pt", 3)
    data = ckpt.load_checkpoint(p, expected_obs_dims={"actor": 8})
    assert data["format_version"] == ckpt.FORMAT_VERSION and data["config"] == {"a": 1} and data["iter"] == 3
    assert data["robot"]["joint_names"] == list(robot.JOINT_NAMES)
    assert data["robot"]["action_scale"] == pytest.approx(robot.ACTION_SCALE.tolist())
    with pytest.raises(ckpt.CheckpointError, match="not found"):
        ckpt.load_checkpoint(tmp_path / "nope.pt")
    with pytest.raises(ckpt.CheckpointError, match="actor: checkpoint 8 vs env 9"):
        ckpt.load_checkpoint(p, expected_obs_dims={"actor": 9})
    bad = dict(torch.load(p, weights_only=False), format_version=99)
    torch.save(bad, tmp_path / "v99.pt")
    with pytest.raises(ckpt.CheckpointError, match="format 99"):
        ckpt.load_checkpoint(tmp_path / "v99.pt")
    torch.save({"actor_state_dict": {}}, tmp_path / "plain.pt")
    with pytest.raises(ckpt.CheckpointError, match="not a fast_warp checkpoint"):
        ckpt.load_checkpoint(tmp_path / "plain.pt")
    (tmp_path / "cut.pt").write_bytes(p.read_bytes()[:100])
    with pytest.raises(ckpt.CheckpointError, match="cannot read"):
        ckpt.load_checkpoint(tmp_path / "cut.pt")


def test_failed_write_keeps_old_file_and_leaves_no_temp(tmp_path, monkeypatch):
    p = _save(tmp_path / "m.pt", 1)
    before = p.read_bytes()

    def half_write(obj, f):
        f.write(b"\x80partial-pickle")
        raise KeyboardInterrupt  # interrupted mid-write

    monkeypatch.setattr(ckpt.torch, "save", half_write)
    with pytest.raises(KeyboardInterrupt):
        _save(p, 2)
    assert p.read_bytes() == before and sorted(x.name for x in tmp_path.iterdir()) == ["m.pt"]


def test_hard_crash_mid_write_keeps_old_file(tmp_path):
    """A process killed (os._exit, no cleanup) after writing bytes but before the rename."""
    p = _save(tmp_path / "m.pt", 1)
    code = textwrap.dedent(f"""
        import os, torch
        from fast_warp.training import checkpoint as ckpt
        os.fsync = lambda fd: os._exit(9)  # die right after the payload hit the temp file
        ckpt.save_checkpoint({str(p)!r}, {{"actor_state_dict": {{"w": torch.zeros(10**6)}}}},
                             config={{}}, obs_layouts=None, obs_dims={{}})
    """)
    assert subprocess.run([sys.executable, "-c", code]).returncode == 9
    assert ckpt.load_checkpoint(p)["iter"] == 1
    assert any(x.name.endswith(".tmp") for x in tmp_path.iterdir())  # the crash really left a partial temp


def test_resume_restores_identical_state(tmp_path):
    a = _runner(0, log_dir=str(tmp_path))
    a.learn(3)
    path = tmp_path / "model_2.pt"
    b = _runner(123)
    assert not torch.equal(b.alg.actor.mlp.first.weight, a.alg.actor.mlp.first.weight)
    b.load(str(path))
    for sa, sb in ((a.alg.actor.state_dict(), b.alg.actor.state_dict()),
                   (a.alg.critic.state_dict(), b.alg.critic.state_dict())):  # fmt: skip
        assert sa.keys() == sb.keys()
        for k in sa:
            torch.testing.assert_close(sa[k], sb[k], rtol=0, atol=0, msg=k)
    oa, ob = a.alg.optimizer.state_dict(), b.alg.optimizer.state_dict()
    assert oa["param_groups"] == ob["param_groups"] and oa["state"].keys() == ob["state"].keys()
    for i in oa["state"]:
        for k, v in oa["state"][i].items():
            torch.testing.assert_close(v, ob["state"][i][k], rtol=0, atol=0)
    assert b.alg.learning_rate == a.alg.learning_rate and b.current_learning_iteration == 3
    with pytest.raises(ckpt.CheckpointError, match="does not match the current env"):
        _runner(0, obs_dim=9).load(str(path))


def test_parts_load_like_the_file(tmp_path):
    path = _save(tmp_path / "m.pt", 5)
    whole = ckpt.load_checkpoint(path)
    parts = ckpt.split_checkpoint(path, part_mib=0.001)  # ~1 KB parts
    assert len(parts) > 1 and all(p.stat().st_size <= 1048 for p in parts)
    path.unlink()
    torch.testing.assert_close(ckpt.load_checkpoint(path)["actor_state_dict"], whole["actor_state_dict"])
    parts[1].unlink()
    with pytest.raises(ckpt.CheckpointError, match="incomplete"):
        ckpt.load_checkpoint(path)
    for p in ckpt.part_paths(path):
        p.unlink()
    with pytest.raises(ckpt.CheckpointError, match="not found"):
        ckpt.load_checkpoint(path)


def test_resume_restores_env_state_and_slim_warm_start_skips_it(tmp_path):
    class StatefulToy(ToyEnv):
        state = {"n": 0}

        def state_dict(self):
            return dict(self.state)

        def load_state_dict(self, s):
            self.state = dict(s)

    torch.manual_seed(0)
    env = StatefulToy(ToyEnvConfig(num_worlds=16, obs_dim=8))
    cfg = build_train_cfg(replace(train_preset("cpu"), actor=TINY, critic=TINY, save_interval=100))
    a = FastRunner(env, cfg, log_dir=str(tmp_path), run_config={}, obs_layouts=env.obs_layouts)
    env.state = {"n": 7}
    a.save(str(tmp_path / "full.pt"))
    env2 = StatefulToy(ToyEnvConfig(num_worlds=16, obs_dim=8))
    b = FastRunner(env2, cfg, log_dir=None, run_config={}, obs_layouts=env2.obs_layouts)
    b.load(str(tmp_path / "full.pt"))
    assert env2.state == {"n": 7}
    ckpt.slim_checkpoint(tmp_path / "full.pt", tmp_path / "slim.pt")
    env3 = StatefulToy(ToyEnvConfig(num_worlds=16, obs_dim=8))
    c = FastRunner(env3, cfg, log_dir=None, run_config={}, obs_layouts=env3.obs_layouts)
    c.load(str(tmp_path / "slim.pt"))
    assert env3.state == {"n": 0}  # a warm start (maybe on other motions) keeps a fresh sampler
