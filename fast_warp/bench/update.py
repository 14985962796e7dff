"""PPO update benchmark (``python -m fast_warp.bench update``): ``FastPPO.update`` alone at a preset's
sizes, on a rollout storage filled with synthetic data (no simulator), for each update path.

Rows (``VARIANTS``): rsl-rl's ``PPO.update`` (``--train.sync_free_update false``) with plain Adam (torch's
default: foreach on CUDA), and the sync-free update with fused Adam or foreach ``capturable`` Adam (which a
device-tensor learning rate needs; on CPU always fused), in TF32 and in bf16 autocast, and the sync-free
update captured as one CUDA graph (``--train.cuda_graph_update``, fused Adam, TF32 or bf16: rows "graphed"
and "graphed-bf16"; CUDA only, without ``--torch_compile_mode``: skipped with a printed reason otherwise,
refused if named in ``variants``). Every row builds a
fresh algorithm from the same seed, fills the storage with the same synthetic rollout (``act()`` on random
observations of the env's widths, random rewards and dones, ``compute_returns``), runs ``warmup`` untimed
updates, then times ``updates`` updates with ``torch.cuda.synchronize`` before and after each; the table
gives the median and the minimum. A timed update is what the runner's ``learn_time`` covers after
``compute_returns``: the minibatch loop, the normaliser update and ``rollout_stats``. On CUDA one more,
untimed, update runs under ``torch.cuda.set_sync_debug_mode("warn")``: the ``syncs`` column counts the
synchronising CUDA calls of the row's update path, ``PPO.update`` / ``_sync_free_update`` /
``_graphed_update`` (without ``rollout_stats``; a graphed row's is a replay once ``warmup + updates`` >= 2).

The ``parity vs eager`` column, for graphed rows (``n/a`` for the others): before timing, the graphed
algorithm and an eager sync-free twin (the same ``TrainConfig`` but ``cuda_graph_update=False``, the same
seed and synthetic rollout) each run 3 updates, each after the first on a new synthetic rollout (drawn
alike for both: what the graph must restage, with the normalisers' rebound std), with
``torch.manual_seed(100 + k)`` before update k (the same shuffles and action samples). It gives the max
over the actor's and critic's parameters of max|θ_graph − θ_eager| / max|θ_eager| after them, and whether
the two loss dicts of update 3 agree to 1e-3 relative (a warm-up, a capture and a replay: an update the
graph got wrong shows here).

``--profile`` then records one more update of each row with ``torch.profiler`` and prints where it goes:
the update's wall time, the device time of its kernels (on a GPU; the CPU time of its ops on a CPU) and
their share of the wall, profiled and unprofiled (well below 1: the device waits on the host, launches
or syncs; near 1: the kernels themselves are the cost), the number of device activities, and the
``--top`` operators by self time.
"""

from __future__ import annotations

import contextlib
import io
import statistics
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, replace
from types import SimpleNamespace

import torch
from tensordict import TensorDict

from fast_warp import robot
from fast_warp.env.config import EnvConfig
from fast_warp.kernels.observations import actor_layout, critic_layout, layout_dim
from fast_warp.training.config import TrainConfig, train_preset


@dataclass(frozen=True)
class Variant:
    """One row: which update, which Adam, which precision, whether the update is one CUDA graph."""

    name: str
    sync_free_update: bool
    fused_adam: bool
    bf16: bool
    cuda_graph_update: bool = False


VARIANTS = (
    Variant("rsl-rl", sync_free_update=False, fused_adam=False, bf16=False),  # today's default path
    Variant("rsl-rl-bf16", sync_free_update=False, fused_adam=False, bf16=True),
    Variant("sync-free", sync_free_update=True, fused_adam=False, bf16=False),
    Variant("sync-free-fused", sync_free_update=True, fused_adam=True, bf16=False),
    Variant("sync-free-bf16", sync_free_update=True, fused_adam=False, bf16=True),
    Variant("sync-free-bf16-fused", sync_free_update=True, fused_adam=True, bf16=True),
    Variant("graphed", sync_free_update=True, fused_adam=True, bf16=False, cuda_graph_update=True),
    Variant("graphed-bf16", sync_free_update=True, fused_adam=True, bf16=True, cuda_graph_update=True),
)
PARITY_UPDATES = 3  # warm-up, capture, replay
PARITY_LOSS_RTOL = 1e-3


def graph_unavailable(device: str, torch_compile_mode: str | None) -> str | None:
    """Why the graphed rows cannot run here (None: they can): ``graph_refusals``, the training's rules."""
    from fast_warp.training.update_graph import graph_refusals

    refusals = graph_refusals(device, True, torch_compile_mode, False)
    return f"cuda_graph_update {'; '.join(refusals)}" if refusals else None


def obs_dims(env: EnvConfig | None = None) -> tuple[int, int, int]:
    """(actor obs, critic obs, actions) widths of the tracking env (no env is built)."""
    env = env or EnvConfig()
    a, c = actor_layout(env.actor_obs, env.com_aware), critic_layout(env.com_aware)
    return layout_dim(a), layout_dim(c), robot.NUM_JOINTS


def build_algorithm(train: TrainConfig, num_envs: int, device: str, seed: int = 0):
    """A ``FastPPO`` for ``train`` whose storage holds one synthetic rollout of ``num_envs`` worlds."""
    from fast_warp.training.ppo import FastPPO, build_train_cfg

    n_act = obs_dims()[2]
    torch.manual_seed(seed)
    gen = torch.Generator(device=device).manual_seed(seed)
    env = SimpleNamespace(num_envs=num_envs, num_actions=n_act)
    cfg = build_train_cfg(train)
    cfg["multi_gpu"] = None
    with contextlib.redirect_stdout(io.StringIO()):  # rsl-rl prints both module trees
        alg = FastPPO.construct_algorithm(_observations(num_envs, device, gen), env, cfg, device)
    alg.train_mode()
    fill_rollout(alg, gen)
    return alg


def _observations(num_envs: int, device: str, gen: torch.Generator) -> TensorDict:
    a_dim, c_dim, _ = obs_dims()
    return TensorDict(
        {
            "policy": torch.randn(num_envs, a_dim, device=device, generator=gen),
            "critic": torch.randn(num_envs, c_dim, device=device, generator=gen),
        },
        batch_size=[num_envs],
        device=device,
    )


def fill_rollout(alg, gen: torch.Generator) -> None:
    """One synthetic rollout into ``alg``'s storage (``act()`` on random observations, random rewards
    and dones), then ``compute_returns`` (which rebinds ``storage.advantages``), all drawn from ``gen``."""
    num_envs, device = alg.storage.num_envs, alg.device
    obs = _observations(num_envs, device, gen)
    with torch.inference_mode():
        for _ in range(alg.storage.num_transitions_per_env):
            alg.act(obs)
            obs = _observations(num_envs, device, gen)
            rewards = torch.rand(num_envs, device=device, generator=gen)
            dones = torch.rand(num_envs, device=device, generator=gen) < 0.02
            time_outs = dones & (torch.rand(num_envs, device=device, generator=gen) < 0.5)
            alg.process_env_step(obs, rewards, dones, {"time_outs": time_outs})
        alg.compute_returns(obs)


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def update_path(alg) -> Callable[[], dict[str, float]]:
    """The update ``alg.update()`` runs, without ``rollout_stats`` (``FastPPO.update_path``)."""
    return alg.update_path()


def count_syncs(alg) -> int | None:
    """Synchronising CUDA calls in one update of ``alg``'s path without ``rollout_stats`` (None off CUDA)."""
    if torch.device(alg.device).type != "cuda":
        return None
    update = update_path(alg)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        torch.cuda.set_sync_debug_mode("warn")
        try:
            update()
        finally:
            torch.cuda.set_sync_debug_mode("default")
    return sum("synchroniz" in str(w.message) for w in caught)


def _losses_agree(a: dict[str, float], b: dict[str, float], rtol: float = PARITY_LOSS_RTOL) -> bool:
    return a.keys() == b.keys() and all(abs(a[k] - b[k]) <= rtol * abs(b[k]) + 1e-12 for k in b)


def _max_rel_diff(alg, ref) -> float:
    """max over the actor's and critic's parameters of max|θ − θ_ref| / max(max|θ_ref|, 1e-12)."""
    pairs = [*zip(alg.actor.parameters(), ref.actor.parameters(), strict=True),
             *zip(alg.critic.parameters(), ref.critic.parameters(), strict=True)]  # fmt: skip
    with torch.no_grad():
        rel = [(p - q).abs().max() / q.abs().max().clamp_min(1e-12) for p, q in pairs]
        return torch.stack(rel).max().item()


def check_parity(train: TrainConfig, num_envs: int, device: str) -> dict:
    """The graphed update vs an eager sync-free twin from seed 0, ``PARITY_UPDATES`` updates each:
    ``max_rel_diff`` of the parameters after them and ``losses_agree`` (the last update's loss dicts)."""
    graphed = build_algorithm(train, num_envs, device, seed=0)
    eager = build_algorithm(replace(train, cuda_graph_update=False), num_envs, device, seed=0)
    losses = []
    for alg in (graphed, eager):
        for k in range(PARITY_UPDATES):
            if k:  # a new rollout: the graph must restage it (and the normalisers' rebound std)
                torch.manual_seed(200 + k)
                fill_rollout(alg, torch.Generator(device=device).manual_seed(200 + k))
            torch.manual_seed(100 + k)  # the same shuffle and action samples for both
            last = alg.update()
        losses.append(last)
    out = dict(max_rel_diff=_max_rel_diff(graphed, eager), losses_agree=_losses_agree(*losses))
    del graphed, eager
    if torch.device(device).type == "cuda":
        torch.cuda.empty_cache()
    return out


def _parity_cell(row: dict) -> str:
    if row.get("max_rel_diff") is None:
        return "n/a"
    return f"{row['max_rel_diff']:.1e}, losses {'agree' if row['losses_agree'] else 'DIFFER'}"


@dataclass
class OpRow:
    """One operator of a profiled update, summed over its calls."""

    name: str
    calls: int
    ms: float  # self device time on a GPU, self CPU time on a CPU
    share: float  # of busy_ms


@dataclass
class UpdateProfile:
    """Where one profiled update's time goes."""

    wall_ms: float
    busy_ms: float  # device time of every kernel on a GPU; summed operator self time on a CPU
    kernels: int  # device activities (kernels, copies, sets) on a GPU; operator calls on a CPU
    ops: list[OpRow]  # every operator, most self time first

    @property
    def busy_share(self) -> float:
        return self.busy_ms / self.wall_ms if self.wall_ms > 0 else 0.0


def profile_update(alg, device: torch.device) -> UpdateProfile:
    """One ``alg.update()`` under ``torch.profiler``, summed per operator."""
    from torch.profiler import ProfilerActivity, profile

    cuda = device.type == "cuda"
    activities = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if cuda else [])
    _sync(device)
    with profile(activities=activities) as prof:
        t0 = time.perf_counter()
        alg.update()
        _sync(device)
        wall = time.perf_counter() - t0
    # The operator rows are the host-side ops; on a GPU each carries the time of the kernels it launched
    # itself. The kernels are rows of their own in the profiler's averages, and so are GPU spans of user
    # annotations (the optimizer's step): both would count twice.
    host = torch.autograd.DeviceType.CPU
    self_us = (lambda e: e.self_device_time_total) if cuda else (lambda e: e.self_cpu_time_total)
    avgs = [e for e in prof.key_averages() if getattr(e, "device_type", host) == host and self_us(e) > 0]
    rows = [(e.key, e.count, self_us(e)) for e in avgs]
    if cuda:  # kernels, memcpys and memsets on the device; not the annotations' spans

        def on_gpu(e) -> bool:
            return getattr(e, "device_type", host) != host and not getattr(e, "is_user_annotation", False)

        gpu_events = [e for e in prof.events() if on_gpu(e)]
        busy, kernels = sum(e.self_device_time_total for e in gpu_events), len(gpu_events)
        unattributed = busy - sum(us for _, _, us in rows)  # kernels no host operator claimed
        if unattributed > 1e-3 * busy:
            rows.append(("(kernels of no operator)", 0, unattributed))
    else:
        busy, kernels = sum(us for _, _, us in rows), sum(n for _, n, _ in rows)
    ops = sorted(
        (OpRow(k, n, us / 1e3, us / busy if busy else 0.0) for k, n, us in rows), key=lambda r: -r.ms
    )
    return UpdateProfile(wall_ms=wall * 1e3, busy_ms=busy / 1e3, kernels=kernels, ops=ops)


def print_profile(name: str, p: UpdateProfile, top: int, device: torch.device, median_s: float) -> None:
    """The profile's summary line and its ``top`` operators; the busy share is also given against the
    row's unprofiled median, since the profiler's own overhead stretches the profiled wall."""
    cuda = device.type == "cuda"
    what, calls = (
        ("device (kernel)", "device activities") if cuda else ("CPU (operator self)", "operator calls")
    )
    print(
        f"\nprofile of one update, {name}: {p.wall_ms:.1f} ms wall, {p.busy_ms:.1f} ms {what} time "
        f"({p.busy_share:.2f} of the profiled wall, {p.busy_ms / (1e3 * median_s):.2f} of the unprofiled "
        f"median), {p.kernels} {calls}\n"
    )
    if cuda and p.kernels == 0:
        print("no device activity was recorded: the profiler could not trace the GPU (CUPTI)")
    print("| operator | calls | self ms | share |")
    print("|---|---:|---:|---:|")
    for r in p.ops[:top]:
        print(f"| {r.name} | {r.calls} | {r.ms:.2f} | {100 * r.share:.1f} % |")


def _update_label(alg) -> str:
    if alg._update_graph is not None:
        return "sync-free, CUDA graph"
    return "sync-free" if alg.sync_free_update else "rsl-rl PPO.update"


def time_variant(
    variant: Variant, train: TrainConfig, num_envs: int, device: str, updates: int, warmup: int,
    profile_top: int = 0,
) -> dict:  # fmt: skip
    """Median / min seconds per ``alg.update()`` for one variant, its sync count and, for a graphed
    variant, its parity with the eager update (``check_parity``, run first, untimed); with
    ``profile_top`` > 0 also one profiled update (``profile_update``), printed and under "profile"."""
    tc = replace(
        train, sync_free_update=variant.sync_free_update, fused_adam=variant.fused_adam, bf16=variant.bf16,
        cuda_graph_update=variant.cuda_graph_update,
    )  # fmt: skip
    parity = check_parity(tc, num_envs, device) if variant.cuda_graph_update else {}  # untimed
    alg = build_algorithm(tc, num_envs, device)
    dev = torch.device(device)
    for _ in range(warmup):
        alg.update()
    times = []
    for _ in range(updates):
        _sync(dev)
        t0 = time.perf_counter()
        alg.update()
        _sync(dev)
        times.append(time.perf_counter() - t0)
    syncs = count_syncs(alg)
    lr = alg.learning_rate  # before the profiled update, which may move an adaptive schedule
    prof = None
    if profile_top > 0:
        try:  # the profile must not cost the timed row
            prof = profile_update(alg, dev)
        except Exception as e:  # any profiler failure: the timings above stand
            print(f"profile of {variant.name} failed: {type(e).__name__}: {e}", flush=True)
    group = alg.optimizer.param_groups[0]
    adam = "fused" if group.get("fused") else "capturable" if group.get("capturable") else "plain"
    row = dict(
        name=variant.name,
        update=_update_label(alg),
        adam=adam,
        precision=("bf16 autocast" if variant.bf16 else "TF32" if dev.type == "cuda" and tc.tf32 else "FP32"),
        median_s=statistics.median(times),
        min_s=min(times),
        syncs=syncs,
        lr=lr,
        profile=prof,
        max_rel_diff=parity.get("max_rel_diff"),
        losses_agree=parity.get("losses_agree"),
    )
    del alg
    if dev.type == "cuda":
        torch.cuda.empty_cache()
    return row


def _chosen(variants: list[str] | None) -> list[Variant]:
    chosen = [v for v in VARIANTS if variants is None or v.name in variants]
    unknown = set(variants or ()) - {v.name for v in VARIANTS}
    if unknown or not chosen:
        raise ValueError(f"unknown variants {sorted(unknown)}; choose from {[v.name for v in VARIANTS]}")
    return chosen


def _runnable(chosen: list[Variant], variants: list[str] | None, reason: str | None) -> list[Variant]:
    """``chosen`` less the graphed rows when they cannot run (``reason``): skipped with a printed line,
    or a ValueError if ``variants`` named one."""
    graphed = [v.name for v in chosen if v.cuda_graph_update]
    if reason is None or not graphed:
        return chosen
    if variants is not None:
        raise ValueError(f"variants {graphed}: {reason}")
    print(f"skipping {', '.join(graphed)}: {reason}")
    return [v for v in chosen if not v.cuda_graph_update]


def bench_update(
    worlds: list[int],
    updates: int = 10,
    device: str | None = None,
    preset: str = "gpu",
    warmup: int = 3,
    variants: list[str] | None = None,
    torch_compile_mode: str | None = None,
    profile_top: int = 0,
) -> list[dict]:
    """Time each variant's PPO update at ``preset``'s model and PPO sizes for every world count; print
    one markdown table per count, and with ``profile_top`` > 0 each row's profile after it."""
    device = device or ("cuda" if torch.cuda.is_available() else "cpu")
    train = replace(train_preset(preset), torch_compile_mode=torch_compile_mode, device=device)
    chosen = _runnable(_chosen(variants), variants, graph_unavailable(device, torch_compile_mode))
    card = torch.cuda.get_device_name(torch.device(device)) if device.startswith("cuda") else "cpu"
    a_dim, c_dim, n_act = obs_dims()
    m = train.actor
    rows = []
    for n in worlds:
        samples = n * train.num_steps_per_env
        print(
            f"\nPPO update on {device} ({card}), torch {torch.__version__}: {n} worlds x "
            f"{train.num_steps_per_env} steps = {samples} samples, {train.num_learning_epochs} epochs x "
            f"{train.num_mini_batches} minibatches; actor/critic {m.kind} {m.num_experts} experts "
            f"{list(m.hidden_dims)}, obs {a_dim}/{c_dim}, {n_act} actions; compile {torch_compile_mode}; "
            f"{warmup} warm-up + {updates} timed updates\n"
        )
        print("| variant | update | Adam | precision | median s | min s | vs first row | syncs | "
              "parity vs eager |")  # fmt: skip
        print("|---|---|---|---|---|---|---|---|---|")
        base = None
        for v in chosen:
            r = time_variant(v, train, n, device, updates, warmup, profile_top)
            base = base or r["median_s"]
            r.update(worlds=n, speedup=base / r["median_s"])
            rows.append(r)
            syncs = "n/a" if r["syncs"] is None else str(r["syncs"])
            print(
                f"| {r['name']} | {r['update']} | {r['adam']} | {r['precision']} | {r['median_s']:.4f} | "
                f"{r['min_s']:.4f} | {r['speedup']:.2f}x | {syncs} | {_parity_cell(r)} |",
                flush=True,
            )
        for r in rows:
            if r["worlds"] == n and r["profile"] is not None:
                print_profile(r["name"], r["profile"], profile_top, torch.device(device), r["median_s"])
    return rows
