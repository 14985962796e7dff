"""Multi-process training on the CPU over gloo: 2 ranks launched like torchrun (WORLD_SIZE/RANK/LOCAL_RANK/
MASTER_* env vars), each running the real ``fast_warp.train`` CLI on its own TrackingEnv worlds.

The worker (``python -m tests.test_distributed <out> <rank> <port> <args...>``) wraps, without replacing,
a few product functions to record what happened: the first gradient all-reduce, the first PPO update
(and the same update replayed without merging), every sampler merge, checkpoint and ONNX writes.
"""

from __future__ import annotations

import copy
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parent.parent
WORLD = 2
TIMEOUT_S = 120  # a 2-process run takes ~20 s on 2 shared cores; a hang (missed collective) fails here
BASE_ARGS = ["--env.num_worlds", "8", "--max_iterations", "1", "--train.num_steps_per_env", "8",
             "--env.sampler.update_every", "4", "--name", "dist"]  # fmt: skip


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _launch(out: Path, args: list[str], extra_env: dict | None = None) -> list[subprocess.CompletedProcess]:
    """Start WORLD ranks as torchrun would and wait for all of them."""
    port = _free_port()
    procs = []
    for rank in range(WORLD):
        env = {**os.environ, "WORLD_SIZE": str(WORLD), "RANK": str(rank), "LOCAL_RANK": str(rank),
               "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(port), "OMP_NUM_THREADS": "1",
               "GIT_PYTHON_REFRESH": "quiet", "CUDA_VISIBLE_DEVICES": "", **(extra_env or {})}  # fmt: skip
        cmd = [sys.executable, "-m", "tests.test_distributed", str(out), str(rank), *args]
        procs.append(subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE))
    done = []
    try:
        for p in procs:
            stdout, stderr = p.communicate(timeout=TIMEOUT_S)
            done.append(subprocess.CompletedProcess(p.args, p.returncode, stdout.decode(), stderr.decode()))
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    return done


# --------------------------------------------------------------------------------------------- worker
def _worker(out: Path, rank: int, args: list[str]) -> None:
    from fast_warp import distributed, train
    from fast_warp.training import checkpoint, ppo

    rec: dict = {"sync": [], "saves": 0, "onnx": 0}

    def spy_make_env(cfg):
        rec["env_cfg"] = (cfg.num_worlds, cfg.seed, cfg.device)
        return make_env(cfg)

    def spy_reduce(self):
        first = "grads_before" not in rec
        if first:
            rec["grads_before"] = [p.grad.clone() for p in self.actor.parameters()]
        reduce(self)
        if first:
            rec["grads_after"] = [p.grad.clone() for p in self.actor.parameters()]

    def spy_update(self):
        if "params_merged" in rec:
            return update(self)
        # The same update on this rank's data alone: a copy with merging off and the same mini-batches.
        local = copy.deepcopy(self)
        local.is_multi_gpu, local.gpu_world_size, local.gpu_global_rank = False, 1, 0
        rec["params_before"] = [p.detach().clone() for p in self.actor.parameters()]
        rng = torch.get_rng_state()
        result = update(self)
        rec["params_merged"] = [p.detach().clone() for p in self.actor.parameters()]
        torch.set_rng_state(rng)
        update(local)  # its normaliser update still all-reduces (rsl-rl checks is_initialized): same on both
        rec["params_local"] = [p.detach().clone() for p in local.actor.parameters()]
        return result

    def spy_sync(self, sampler):
        arrays = distributed.window_arrays(sampler)
        local = [torch.from_numpy(a.numpy().copy()) for a in arrays]
        sync(self, sampler)
        rec["sync"].append((local, [torch.from_numpy(a.numpy().copy()) for a in arrays]))

    def spy_save(*a, **k):
        rec["saves"] += 1
        return save(*a, **k)

    def spy_onnx(*a, **k):
        rec["onnx"] += 1
        return onnx(*a, **k)

    process = ppo.FastPPO.process_env_step

    def nan_at_step_3(self, obs, rewards, dones, extras):  # this rank's env returns one NaN reward
        if self.storage.step == 2:
            rewards = rewards.clone()
            rewards[0] = float("nan")
        return process(self, obs, rewards, dones, extras)

    if os.environ.get("FW_TEST_NAN_RANK") == str(rank):
        ppo.FastPPO.process_env_step = nan_at_step_3
    make_env, reduce, update = train.make_env, ppo.PPO.reduce_parameters, ppo.FastPPO.update
    from fast_warp.training import onnx_export  # train() imports the exporter when it needs it

    sync, save = distributed.SamplerSync.__call__, checkpoint.save_checkpoint
    onnx = onnx_export.export_policy_onnx
    train.make_env, ppo.PPO.reduce_parameters, ppo.FastPPO.update = spy_make_env, spy_reduce, spy_update
    distributed.SamplerSync.__call__, checkpoint.save_checkpoint = spy_sync, spy_save
    onnx_export.export_policy_onnx = spy_onnx

    rec["run_dir"] = str(train.train(train.parse([*args, "--out", str(out / f"out{rank}")])))
    torch.save(rec, out / f"rank{rank}.pt")


# ----------------------------------------------------------------------------------------------- tests
def test_split_worlds_and_device_rules():
    from fast_warp.distributed import rank_device, split_worlds

    assert split_worlds(8192, 2) == 4096
    with pytest.raises(ValueError, match=r"TOTAL over all 2 processes.*multiple of 2.*--env.num_worlds 8"):
        split_worlds(7, 2)
    with pytest.raises(ValueError, match="multiple of 4"):
        split_worlds(2, 4)
    assert rank_device("cpu", 1) == "cpu"
    with pytest.raises(ValueError, match="cuda:LOCAL_RANK"):
        rank_device("cuda:0", 1)


@pytest.fixture(scope="module")
def two_ranks(tmp_path_factory) -> tuple[Path, list[dict]]:
    out = tmp_path_factory.mktemp("dist")
    procs = _launch(out, BASE_ARGS)
    for rank, p in enumerate(procs):
        assert p.returncode == 0, f"rank {rank} failed:\n{p.stdout[-3000:]}\n{p.stderr[-5000:]}"
    return out, [torch.load(out / f"rank{r}.pt", weights_only=False) for r in range(WORLD)]


def test_ranks_get_their_share_of_worlds_and_own_seeds(two_ranks):
    _, (r0, r1) = two_ranks
    assert r0["env_cfg"] == (4, 0, "cpu") and r1["env_cfg"] == (4, 1, "cpu")


def test_gradients_are_averaged_over_ranks(two_ranks):
    _, (r0, r1) = two_ranks
    for g0, g1, m0, m1 in zip(r0["grads_before"], r1["grads_before"], r0["grads_after"], r1["grads_after"],
                              strict=True):  # fmt: skip
        torch.testing.assert_close(m0, (g0 + g1) / 2, rtol=1e-5, atol=1e-7)
        assert torch.equal(m0, m1)
    assert any(not torch.allclose(a, b) for a, b in zip(r0["grads_before"], r1["grads_before"], strict=True))


def test_actor_identical_after_update_and_unlike_local_update(two_ranks):
    _, (r0, r1) = two_ranks
    for a, b in zip(r0["params_before"], r1["params_before"], strict=True):
        assert torch.equal(a, b)  # rank 0's initial network was broadcast
    for a, b in zip(r0["params_merged"], r1["params_merged"], strict=True):
        assert torch.equal(a, b)
    for r in (r0, r1):
        merged = r["params_merged"]
        diff = max((m - loc).abs().max().item() for m, loc in zip(merged, r["params_local"], strict=True))
        moved = max((m - b).abs().max().item() for m, b in zip(merged, r["params_before"], strict=True))
        assert moved > 0 and diff > 1e-6, (moved, diff)


def test_sampler_windows_are_summed_over_ranks(two_ranks):
    _, (r0, r1) = two_ranks
    assert len(r0["sync"]) == len(r1["sync"]) == 2  # 8 env steps, update every 4
    visits = 0.0
    for (loc0, mer0), (loc1, mer1) in zip(r0["sync"], r1["sync"], strict=True):
        for a0, a1, m0, m1 in zip(loc0, loc1, mer0, mer1, strict=True):
            assert torch.equal(m0, a0 + a1) and torch.equal(m1, a0 + a1)
        visits += float(loc0[1].sum() + loc1[1].sum())
    assert visits > 0  # episodes did end, so the check compared real counts


def test_only_rank0_writes(two_ranks):
    out, (r0, r1) = two_ranks
    assert r0["run_dir"] == r1["run_dir"]
    run = Path(r0["run_dir"])
    assert run.parent == out / "out0" and not (out / "out1").exists()
    names = {p.name for p in run.iterdir()}
    assert {"config.json", "distributed.json", "model_0.pt", "train_log.txt", "policy.onnx"} <= names
    assert any(n.startswith("events.out.tfevents") for n in names)
    assert r0["saves"] >= 1 and r0["onnx"] == 1 and (r1["saves"], r1["onnx"]) == (0, 0)
    assert '"num_worlds": 8' in (run / "config.json").read_text()  # the user's total


def test_time_budget_stops_every_rank_at_the_same_iteration(tmp_path):
    # Rank 0's clock crosses the budget in iteration 0; a rank that went on would block in a collective.
    args = [*BASE_ARGS, "--max_iterations", "3", "--max_minutes", "1e-6", "--export_onnx", "false"]
    procs = _launch(tmp_path, args)
    for rank, p in enumerate(procs):
        assert p.returncode == 0, f"rank {rank} failed:\n{p.stderr[-5000:]}"
    recs = [torch.load(tmp_path / f"rank{r}.pt", weights_only=False) for r in range(WORLD)]
    assert [len(r["sync"]) for r in recs] == [2, 2]  # one iteration of 8 steps on both ranks
    assert sorted(p.name for p in Path(recs[0]["run_dir"]).glob("model_*.pt")) == ["model_0.pt"]


def test_a_nan_on_one_rank_stops_every_rank(tmp_path):
    """Rank 1's env returns a NaN reward at step 3 of 8: both ranks raise at the rollout's end (one
    all-reduce of the NaN record), instead of rank 0 waiting in the update for a rank that stopped."""
    procs = _launch(tmp_path, [*BASE_ARGS, "--export_onnx", "false"], {"FW_TEST_NAN_RANK": "1"})
    assert [p.returncode != 0 for p in procs] == [True, True]
    assert "NaN values in its rewards (on another GPU)" in procs[0].stderr, procs[0].stderr[-3000:]
    assert "NaN values in its rewards (first at step 3 of 8)" in procs[1].stderr, procs[1].stderr[-3000:]
    assert not (tmp_path / "rank0.pt").exists() and not (tmp_path / "rank1.pt").exists()


def test_indivisible_world_count_fails_clearly(tmp_path, monkeypatch):
    # In-process through the real CLI: the check runs before any communication, as on every torchrun rank.
    from fast_warp import train

    for key, value in {"WORLD_SIZE": "2", "RANK": "1", "LOCAL_RANK": "1"}.items():
        monkeypatch.setenv(key, value)
    msg = "--env.num_worlds 7 is the TOTAL over all 2 processes and must be a multiple of 2"
    with pytest.raises(ValueError, match=msg.replace(".", r"\.")):
        train.train(train.parse(["--env.num_worlds", "7", "--out", str(tmp_path / "out")]))
    assert not (tmp_path / "out").exists()


if __name__ == "__main__":
    _worker(Path(sys.argv[1]), int(sys.argv[2]), sys.argv[3:])
