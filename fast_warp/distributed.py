"""Multi-GPU pretraining: one process per GPU under torchrun, each simulating its own share of the worlds.

    torchrun --standalone --nproc-per-node 2 -m fast_warp.train --preset gpu --env.num_worlds 8192

* ``--env.num_worlds`` is the TOTAL over all processes; it must divide by the world size (clear error
  otherwise). Each rank simulates ``num_worlds / world_size`` worlds on ``cuda:LOCAL_RANK``
  (``--env.device cpu`` runs the same code on CPU over gloo, as the tests do).
* Seeds: rank r uses ``env.seed + r`` (motion sampling, randomisation, observation noise) and
  ``train.seed + r`` (action noise); rank 0's initial network is broadcast by rsl-rl before learning.
* Gradients, the KL for the adaptive LR and the observation normaliser are merged by rsl-rl 5.5
  (``PPO.reduce_parameters``, ``EmpiricalNormalization``); :class:`DistributedRunner` replaces rsl-rl's
  process-group setup, which hard-codes NCCL and cuda devices.
* Adaptive sampling: :class:`SamplerSync` sums the sampler's window counts over ranks before every
  sampler update, so all ranks fold identical global failure statistics and sample from the same
  distributions.
* Only rank 0 creates the run folder and writes config.json, TensorBoard events, train_log.txt,
  checkpoints and policy.onnx; the others get the same run folder path and write nothing. Console
  episode statistics are rank 0's worlds; throughput (steps/s) counts all ranks.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch
import torch.distributed as dist
import warp as wp

from fast_warp.training.ppo import FastRunner, TrainConfig
from fast_warp.training.progress import TimeBudgetReached

if TYPE_CHECKING:
    from fast_warp.env import EnvConfig, TrackingEnv
    from fast_warp.kernels.sampler import AdaptiveSampler

# NVLink SHARP / multicast stays off: on a shared multi-GPU host a program that uses it can leave the GPUs
# unusable until the host is serviced. setdefault, so a user can override it.
NO_MULTICAST_ENV = {
    "NCCL_NVLS_ENABLE": "0",
    "TORCH_SYMM_MEM_DISABLE_MULTICAST": "1",
    "NVSHMEM_DISABLE_NVLS": "1",
}


def torchrun_world() -> tuple[int, int, int]:
    """(world_size, rank, local_rank) from the variables torchrun sets; (1, 0, 0) without them."""
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local_rank = int(os.environ.get("LOCAL_RANK", str(rank)))
    if world_size < 1 or not 0 <= rank < world_size or not 0 <= local_rank < world_size:
        raise ValueError(
            f"bad torchrun variables WORLD_SIZE={world_size} RANK={rank} LOCAL_RANK={local_rank}"
        )
    return world_size, rank, local_rank


def split_worlds(total: int, world_size: int) -> int:
    """Worlds per rank; ``total`` (``--env.num_worlds``) is the total over all ranks."""
    if total < world_size or total % world_size:
        near = max(world_size, round(total / world_size) * world_size)
        raise ValueError(
            f"--env.num_worlds {total} is the TOTAL over all {world_size} processes and must be a multiple "
            f"of {world_size} (e.g. --env.num_worlds {near}); "
            f"each process simulates num_worlds / {world_size}"
        )
    return total // world_size


def rank_device(requested: str | None, local_rank: int) -> str:
    """This rank's device: ``cuda:LOCAL_RANK`` (requested None, "cuda" or that exact device), or "cpu"."""
    if requested == "cpu" or (requested is None and not torch.cuda.is_available()):
        return "cpu"
    if requested not in (None, "cuda", f"cuda:{local_rank}"):
        raise ValueError(
            f"--env.device {requested!r} under torchrun: leave it unset (or 'cuda') so that each process "
            f"uses cuda:LOCAL_RANK, or pass 'cpu'"
        )
    if not torch.cuda.is_available() or local_rank >= torch.cuda.device_count():
        n = torch.cuda.device_count() if torch.cuda.is_available() else 0
        raise ValueError(
            f"LOCAL_RANK {local_rank} needs cuda:{local_rank}, but {n} CUDA device(s) are visible"
        )
    return f"cuda:{local_rank}"


class SamplerSync:
    """``AdaptiveSampler.pre_update`` hook: sums the window counts (segment failures and visits, motion
    failures and episodes) over all ranks in place. Counts are whole numbers, so the sum is exact and every
    rank then folds the same global statistics into identical distributions."""

    def __call__(self, sampler: AdaptiveSampler) -> None:
        # Same call order on every rank: sampler.step() runs once per env step and all ranks step in lockstep.
        for arr in window_arrays(sampler):
            dist.all_reduce(wp.to_torch(arr), op=dist.ReduceOp.SUM)  # aliases the Warp array


def window_arrays(sampler: AdaptiveSampler) -> tuple[wp.array, ...]:
    """The sampler's per-window counts, in the order SamplerSync reduces them."""
    return sampler.seg_fail_win, sampler.seg_visit_win, sampler.mot_fail_win, sampler.mot_ep_win


@dataclass(frozen=True)
class DistContext:
    world_size: int
    rank: int
    local_rank: int
    device: str  # this rank's env and training device
    backend: str  # "nccl" (cuda) or "gloo" (cpu)

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    def localize(self, env: EnvConfig, tc: TrainConfig) -> tuple[EnvConfig, TrainConfig]:
        """This rank's env and train configs: its share of the worlds, its device and its seeds."""
        if tc.device is not None and torch.device(tc.device).type != torch.device(self.device).type:
            raise ValueError(
                f"--train.device {tc.device!r} under torchrun: leave it unset (= the env's device)"
            )
        env = replace(
            env,
            num_worlds=split_worlds(env.num_worlds, self.world_size),
            device=self.device,
            seed=env.seed + self.rank,
        )
        return env, replace(tc, seed=tc.seed + self.rank, device=self.device)

    def attach(self, env: TrackingEnv) -> None:
        """Merge the adaptive-sampling statistics of all ranks before every sampler update."""
        env.sampler.pre_update = SamplerSync()

    def broadcast(self, obj: Any) -> Any:
        """Rank 0's ``obj`` on every rank (picklable objects)."""
        box = [obj]
        dist.broadcast_object_list(box, src=0)
        return box[0]

    def write_info(self, run_dir: Path, worlds_per_rank: int) -> None:
        """``distributed.json`` next to config.json (whose num_worlds is the total), rank 0 only."""
        if self.is_main:
            info = {
                "world_size": self.world_size,
                "backend": self.backend,
                "worlds_per_rank": worlds_per_rank,
            }
            (run_dir / "distributed.json").write_text(json.dumps(info, indent=2) + "\n")

    def close(self) -> None:
        if dist.is_initialized():
            dist.destroy_process_group()


def init_from_env(env: EnvConfig) -> DistContext | None:
    """Start the process group when launched by torchrun with WORLD_SIZE > 1; None for a single process.

    The world count and device are checked before any communication, so a bad value fails every rank with
    the same message instead of hanging the others."""
    world_size, rank, local_rank = torchrun_world()
    if world_size == 1:
        return None
    split_worlds(env.num_worlds, world_size)
    device = rank_device(env.device, local_rank)
    backend = "nccl" if device.startswith("cuda") else "gloo"
    for key, value in NO_MULTICAST_ENV.items():
        os.environ.setdefault(key, value)
    if backend == "nccl":
        torch.cuda.set_device(local_rank)  # NCCL and default CUDA allocations on this rank's GPU
    if not dist.is_initialized():
        dist.init_process_group(backend=backend, rank=rank, world_size=world_size)
    return DistContext(world_size, rank, local_rank, device, backend)


class DistributedRunner(FastRunner):
    """FastRunner on a process group from :func:`init_from_env` (any backend; rsl-rl's own setup hard-codes
    NCCL on cuda:LOCAL_RANK). Checkpoints from rank 0 only; a ``max_seconds`` budget stops every rank
    after the same iteration (rank 0's clock decides)."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._rank0_log = self.logger.log
        self.logger.log = self._synced_log  # the loop calls logger.log on every rank once per iteration

    def _configure_multi_gpu(self) -> None:
        """rsl-rl's setup minus init_process_group (already done) and the cuda-only device check."""
        if not dist.is_initialized():
            raise RuntimeError(
                "DistributedRunner needs a process group: call fast_warp.distributed.init_from_env"
            )
        self.gpu_world_size = dist.get_world_size()
        self.gpu_global_rank = dist.get_rank()
        self.gpu_local_rank = int(os.environ.get("LOCAL_RANK", str(self.gpu_global_rank)))
        self.is_distributed = self.gpu_world_size > 1
        self.cfg["multi_gpu"] = (
            {"global_rank": self.gpu_global_rank, "local_rank": self.gpu_local_rank,
             "world_size": self.gpu_world_size}
            if self.is_distributed else None
        )  # fmt: skip
        dev = torch.device(self.device)
        if dev.type == "cuda" and dev.index != self.gpu_local_rank:
            raise ValueError(f"device {self.device!r} does not match cuda:{self.gpu_local_rank} (LOCAL_RANK)")

    def _synced_log(self, *args, **kwargs) -> None:
        stop = False
        try:
            self._rank0_log(*args, **kwargs)  # raises TimeBudgetReached on rank 0 only (its logger writes)
        except TimeBudgetReached:
            stop = True
        if self.logger.deadline is None:  # same on every rank (same max_seconds): no collective needed
            return
        flag = torch.tensor([int(stop)], device=self.device)
        dist.broadcast(flag, src=0)
        if flag.item():
            raise TimeBudgetReached

    def save(self, path: str, infos: dict | None = None) -> None:
        if self.gpu_global_rank == 0:
            super().save(path, infos)

    def load(self, path: str, *args, **kwargs):
        infos = super().load(path, *args, **kwargs)
        if self.gpu_global_rank > 0:  # the checkpoint holds rank 0's RNG state: decorrelate action noise
            torch.manual_seed(int(torch.randint(0, 2**62, (1,))) + self.gpu_global_rank)
        return infos
