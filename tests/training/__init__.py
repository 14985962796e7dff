"""Shared test fixture: a tiny, learnable rsl-rl VecEnv (not the product env).

Task: output the hidden target ``tanh(obs @ M)``; reward ``track`` = exp(-|a - target|^2 / A) minus a
small action-rate term. Episodes time out after ``max_episode_length`` steps or end early when the
error is large, so dones, time-outs and extras["log"] (per-term means, success rate) all get exercised.
"""

from __future__ import annotations

from dataclasses import dataclass

import pytest
import torch
from tensordict import TensorDict
from torch.utils._python_dispatch import TorchDispatchMode


@pytest.fixture(autouse=True)
def one_torch_thread():
    """Tiny models on a shared 2-core box run ~10x faster single-threaded (no OpenMP spinning)."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def spy_reads(monkeypatch) -> list[str]:
    """Record every tensor -> Python conversion, host copy (``.cpu()``) and data-dependent shape (nonzero,
    boolean-mask indexing, masked_select): each is a host sync on CUDA. Active while ``monkeypatch`` (a
    ``monkeypatch.context()``) is; returns the list the names are appended to. ``.to(device)`` is not
    watched: on a CPU test the training device is the host."""
    calls: list[str] = []

    def spy(name):
        orig = getattr(torch.Tensor, name)

        def wrapped(self, *args, **kwargs):
            calls.append(name)
            return orig(self, *args, **kwargs)

        return wrapped

    for name in ("item", "tolist", "__bool__", "__float__", "__int__", "__index__", "numpy", "cpu",
                 "nonzero", "masked_select"):  # fmt: skip
        monkeypatch.setattr(torch.Tensor, name, spy(name))
    for name in ("nonzero", "masked_select", "argwhere"):  # data-dependent shapes: the host needs the count
        orig_fn = getattr(torch, name)
        monkeypatch.setattr(torch, name, lambda *a, _f=orig_fn, _n=name, **k: calls.append(_n) or _f(*a, **k))
    getitem = torch.Tensor.__getitem__

    def spied_getitem(self, index):
        parts = index if isinstance(index, tuple) else (index,)
        if any(isinstance(i, torch.Tensor) and i.dtype == torch.bool for i in parts):
            calls.append("__getitem__[bool mask]")
        return getitem(self, index)

    monkeypatch.setattr(torch.Tensor, "__getitem__", spied_getitem)
    return calls


# aten ops that synchronise with the host on CUDA where no Python conversion shows it (``spy_reads`` cannot
# see them): a value read inside the op (``torch.normal`` checks std >= 0), an output size that depends
# on the data, or a comparison returned to the host. ``repeat_interleave`` with tensor repeats is one
# unless its ``output_size`` is given (``SIZE_SYNC_OPS``).
HOST_SYNC_OPS = frozenset({
    "aten._local_scalar_dense.default", "aten.is_nonzero.default", "aten.equal.default",
    "aten.nonzero.default", "aten.nonzero_numpy.default", "aten.argwhere.default",
    "aten.masked_select.default", "aten.bincount.default",
    "aten._unique2.default", "aten.unique_dim.default", "aten.unique_consecutive.default",
    "aten.normal.Tensor_Tensor", "aten.normal.float_Tensor",
})  # fmt: skip


# (``x.repeat_interleave(repeats)`` reaches the tracer as this op: its self_Tensor form decomposes into it)
SIZE_SYNC_OPS = frozenset({"aten.repeat_interleave.Tensor"})


class SyncOpTrace(TorchDispatchMode):
    """Within the block, records every aten op of ``HOST_SYNC_OPS``, every ``SIZE_SYNC_OPS`` op called
    without ``output_size``, and every index by a boolean mask (``aten.index.Tensor``/``index_put`` with
    a bool index tensor: a nonzero inside), in ``self.ops``."""

    def __init__(self) -> None:
        super().__init__()
        self.ops: list[str] = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        name = str(func)
        if name in HOST_SYNC_OPS or (name in SIZE_SYNC_OPS and kwargs.get("output_size") is None):
            self.ops.append(name)
        elif (
            name.startswith(("aten.index.", "aten.index_put"))
            and len(args) > 1
            and any(isinstance(i, torch.Tensor) and i.dtype == torch.bool for i in args[1])
        ):
            self.ops.append(f"{name}[bool mask]")
        return func(*args, **kwargs)


def collect_rollout(alg, env, steps: int) -> None:
    """Fill ``alg``'s storage with ``steps`` env steps from ``env`` and compute the returns."""
    obs = env.get_observations()
    with torch.inference_mode():
        for _ in range(steps):
            obs, r, d, ex = env.step(alg.act(obs))
            alg.process_env_step(obs, r, d, ex)
        alg.compute_returns(obs)


def algorithm_state(alg) -> dict[str, torch.Tensor]:
    """Actor, critic and Adam state of a PPO algorithm, flat: what two update paths must agree on."""
    out = {f"actor.{k}": v for k, v in alg.actor.state_dict().items()}
    out.update({f"critic.{k}": v for k, v in alg.critic.state_dict().items()})
    for i, p in enumerate(alg.optimizer.param_groups[0]["params"]):
        for k, v in alg.optimizer.state[p].items():
            out[f"adam.{i}.{k}"] = v
    return out


@dataclass
class ToyEnvConfig:
    num_worlds: int = 16
    obs_dim: int = 8
    num_actions: int = 3
    episode_length: int = 20
    seed: int = 0
    device: str = "cpu"
    in_place_obs: bool = False  # refresh one observation buffer in place, as TrackingEnv does
    fail_error: float = 4.0  # an episode fails (ends early) when the mean squared action error exceeds this


class ToyEnv:
    def __init__(self, cfg: ToyEnvConfig) -> None:
        self.cfg = cfg
        self.num_envs, self.num_actions, self.device = cfg.num_worlds, cfg.num_actions, cfg.device
        self.max_episode_length = cfg.episode_length
        self.gen = torch.Generator().manual_seed(cfg.seed)
        self.mix = torch.randn(cfg.obs_dim, cfg.num_actions, generator=self.gen)
        self.episode_length_buf = torch.zeros(self.num_envs, dtype=torch.long)
        self.obs_layouts = {"policy": '{"x": [0, 8]}', "critic": '{"x": [0, 8], "target": [8, 11]}'}
        self.last_action = torch.zeros(self.num_envs, cfg.num_actions)
        self.x = torch.randn(self.num_envs, cfg.obs_dim, generator=self.gen)

    def _target(self) -> torch.Tensor:
        return torch.tanh(self.x @ self.mix)

    def get_observations(self) -> TensorDict:
        critic = torch.cat([self.x, self._target()], dim=-1)
        if self.cfg.in_place_obs:
            if not hasattr(self, "_buf"):
                self._buf = TensorDict(
                    {"policy": self.x.clone(), "critic": critic}, batch_size=[self.num_envs]
                )
            self._buf["policy"].copy_(self.x)
            self._buf["critic"].copy_(critic)
            return self._buf
        return TensorDict({"policy": self.x.clone(), "critic": critic}, batch_size=[self.num_envs])

    def step(self, actions: torch.Tensor):
        err = (actions - self._target()).square().mean(-1)
        track = torch.exp(-err)
        rate = 0.01 * (actions - self.last_action).square().mean(-1)
        rewards = track - rate
        self.last_action = actions.clone()
        self.episode_length_buf += 1
        failed = err > self.cfg.fail_error
        time_outs = self.episode_length_buf >= self.max_episode_length
        dones = failed | time_outs
        extras = {
            "time_outs": time_outs & ~failed,
            "log": {"Episode_Reward/track": track.mean(), "Episode_Reward/action_rate": -rate.mean()},
        }
        if dones.any():
            extras["log"]["Metrics/success_rate"] = (~failed[dones]).float().mean()
        ids = dones.nonzero().flatten()
        self.episode_length_buf[ids] = 0
        self.last_action[ids] = 0
        self.x = torch.randn(self.num_envs, self.cfg.obs_dim, generator=self.gen)
        return self.get_observations(), rewards, dones.long(), extras
