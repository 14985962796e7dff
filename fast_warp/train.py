"""Train the FAST general motion-tracking policy (MoE actor-critic, PPO) on the G1.

python -m fast_warp.train                      # tiny CPU run on the bundled motions (minutes)
python -m fast_warp.train --preset gpu         # the paper's setup: 4096 worlds, 12 experts
python -m fast_warp.train --env.num_worlds 64 --train.learning_rate 5e-4 --max_iterations 50
python -m fast_warp.train --resume runs/<run>/model_500.pt
python -m fast_warp.train --preset gpu --env.actor_obs robot --init_from fast_warp/data/checkpoints/base.pt
torchrun --standalone --nproc-per-node 2 -m fast_warp.train --preset gpu --env.num_worlds 8192  # 2 GPUs
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Literal

from fast_warp import config_cli as cc
from fast_warp.cli_errors import fail, user_errors
from fast_warp.env.config import EnvConfig
from fast_warp.training.config import ENV_PRESETS, PRESETS, TrainConfig, train_preset

# torch, rsl-rl, mujoco-warp and the env load in the functions that use them, after the arguments parse:
# ``--help`` and a refused flag answer in about a second instead of after several seconds of imports.
if TYPE_CHECKING:
    from fast_warp.env.tracking import TrackingEnv

PROG = "python -m fast_warp.train"


@dataclass
class RunConfig:
    preset: Literal["cpu", "gpu"] = "cpu"  # base defaults: "cpu" tiny run on 2 cores, "gpu" the paper's setup
    name: str = "g1_tracking"  # run folder is <out>/<YYYYmmdd_HHMMSS>_<name>
    out: str = "runs"  # parent folder of run folders
    resume: str | None = None  # checkpoint (.pt) to continue from (models, optimizer, LR, iteration)
    # warm start from a checkpoint whose observation layout may drop terms (a "full" base onto
    # --env.actor_obs robot): weights, normalisers, LR and iteration; fresh Adam and sampler
    init_from: str | None = None
    max_iterations: int | None = None  # shortcut for --train.max_iterations
    max_minutes: float | None = None  # wall-clock budget: stop + checkpoint after the iteration crossing it
    torch_threads: int = 0  # torch CPU threads (0: torch's default; 1 is fastest for tiny models)
    export_onnx: bool = True  # write policy.onnx (deployable actor) at the end
    verbose: bool = False  # also print rsl-rl's actor/critic module trees when the models are built
    env: EnvConfig = field(default_factory=EnvConfig)
    train: TrainConfig = field(default_factory=TrainConfig)


def default_config(preset: str = "cpu") -> RunConfig:
    env = cc.apply_overrides(EnvConfig(), ENV_PRESETS[preset], strict=False)
    return RunConfig(
        preset=preset, env=env, train=train_preset(preset), torch_threads=1 if preset == "cpu" else 0
    )


def parse(argv: list[str] | None = None) -> RunConfig:
    """Preset first (it picks the defaults), then every other flag on top."""
    argv = sys.argv[1:] if argv is None else argv
    pre = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    pre.add_argument("--preset", choices=PRESETS, default="cpu")
    preset = pre.parse_known_args(argv)[0].preset
    return cc.parse_args(default_config(preset), argv, description=__doc__, prog="python -m fast_warp.train")


def make_env(cfg: EnvConfig) -> TrackingEnv:
    """The only env-dependent line: TrackingEnv builds and resets itself (the runner never resets)."""
    from fast_warp.env.tracking import TrackingEnv
    from fast_warp.first_run import announce_compile

    announce_compile(cfg.device)
    with user_errors(PROG):  # missing/empty motion folder, truncated file, num_worlds 0: one line
        return TrackingEnv(cfg)


def _graph_update_conflicts(cfg: RunConfig) -> list[str]:
    """--train.cuda_graph_update's refusals (FastPPO's rules), before the env and the run folder exist."""
    t = cfg.train
    if not t.cuda_graph_update:
        return []
    from fast_warp.training.update_graph import graph_refusals

    device = t.device or cfg.env.device
    if device is None:  # the env's own default
        from fast_warp.sim.batched import default_device

        device = default_device()
    multi_gpu = int(os.environ.get("WORLD_SIZE", "1")) > 1  # torchrun
    refusals = graph_refusals(device, t.sync_free_update, t.torch_compile_mode, multi_gpu)
    return [f"--train.cuda_graph_update: {r}" for r in refusals]


def check_args(cfg: RunConfig) -> None:
    """Refuse values that would fail late (after the env is built) or train nothing."""
    from fast_warp.motions.corpus import is_corpus_spec
    from fast_warp.sim.scene import CONTACT_PAIRS_YAML

    iters = cfg.train.max_iterations if cfg.max_iterations is None else cfg.max_iterations
    # 0 iterations: only with --init_from, which then writes the transferred policy itself, untrained
    least = 0 if cfg.init_from else 1
    bad = [f"--max_iterations {iters}: must be >= 1 (0 only with --init_from)"] if iters < least else []
    preset_iters = default_config(cfg.preset).train.max_iterations
    if cfg.max_iterations is not None and preset_iters != cfg.train.max_iterations != cfg.max_iterations:
        bad.append(f"--max_iterations {cfg.max_iterations} and --train.max_iterations "
                   f"{cfg.train.max_iterations}: give one of them")  # fmt: skip
    for k in ("num_mini_batches", "num_learning_epochs", "num_steps_per_env"):
        if getattr(cfg.train, k) < 1:
            bad.append(f"--train.{k} {getattr(cfg.train, k)}: must be >= 1")
    if cfg.env.num_worlds < 1:
        bad.append(f"--env.num_worlds {cfg.env.num_worlds}: must be >= 1")
    if cfg.env.motion_root is not None and not is_corpus_spec(cfg.env.motions):
        bad.append(f"--env.motion_root is only read for a corpus, not --env.motions {cfg.env.motions}")
    scene = cfg.env.sim.scene
    if scene.collisions != "corpus" and Path(scene.contact_pairs).resolve() != CONTACT_PAIRS_YAML.resolve():
        bad.append(f"--env.sim.scene.contact_pairs is only read with --env.sim.scene.collisions corpus, "
                   f"not {scene.collisions}")  # fmt: skip
    if iters == 0 and cfg.max_minutes is not None:
        bad.append(f"--max_minutes {cfg.max_minutes} with --max_iterations 0: nothing is trained")
    for name in ("actor", "critic"):
        m = getattr(cfg.train, name)
        if m.gate_hidden_dim is not None and (m.gate_hidden_dim < 1 or m.kind != "moe"):
            bad.append(f"--train.{name}.gate_hidden_dim {m.gate_hidden_dim}: must be >= 1, and "
                       f"--train.{name}.kind moe")  # fmt: skip
    bad += _graph_update_conflicts(cfg)
    if cfg.resume and cfg.init_from:
        bad.append("--resume and --init_from: give one of them (--resume continues a run exactly, "
                   "--init_from warm-starts a new one)")  # fmt: skip
    if bad:
        fail(PROG, "; ".join(bad))
    from fast_warp.motions.sets import find_motion_files

    with user_errors(PROG):  # a missing or empty motion source: before minutes go into compiling
        find_motion_files(cfg.env.motions, cfg.env.motion_root)
    for path in (cfg.resume, cfg.init_from):
        if path:
            from fast_warp.training.checkpoint import load_checkpoint

            with user_errors(PROG):
                data = load_checkpoint(path)  # readable, a fast_warp checkpoint, safe classes
    if cfg.init_from:  # the layouts match by name before minutes go into building the env
        from fast_warp.kernels.observations import actor_layout, critic_layout
        from fast_warp.training.layout_transfer import LayoutTransferError, group_columns

        env = cfg.env
        new = {"policy": actor_layout(env.actor_obs, env.com_aware), "critic": critic_layout(env.com_aware)}
        try:
            group_columns(data.get("obs_layouts"), {g: [(t.name, t.size) for t in v] for g, v in new.items()})
        except LayoutTransferError as e:
            fail(PROG, f"--init_from {cfg.init_from} does not fit this run: {e}")


def new_run_dir(out: str, name: str) -> Path:
    """<out>/<stamp>_<name>, or with _2, _3, ... if a run of that name started in the same second."""
    base = Path(out) / f"{time.strftime('%Y%m%d_%H%M%S')}_{name}"
    for i in range(1, 1000):
        path = base if i == 1 else base.with_name(f"{base.name}_{i}")
        try:
            path.mkdir(parents=True, exist_ok=False)
            return path
        except FileExistsError:
            continue
    raise FileExistsError(f"{base}: 999 runs of this name in one second")


def keep_gate_widths(tc: TrainConfig, data: dict) -> TrainConfig:
    """``tc`` with each MoE's gate hidden width set to the loaded checkpoint ``data``'s (unless given):
    the width follows the input width by default, and a warm start onto fewer inputs must keep the
    gate's, as must every ``--resume`` of such a run."""
    models = {}
    for name, key in (("actor", "actor_state_dict"), ("critic", "critic_state_dict")):
        m, gate = getattr(tc, name), data[key].get("mlp.gate.0.weight")
        if m.kind == "moe" and m.gate_hidden_dim is None and gate is not None:
            models[name] = replace(m, gate_hidden_dim=int(gate.shape[0]))
    return replace(tc, **models)


# where and how fast a run goes, not what it learns: a difference here changes no task
_BOOKKEEPING = frozenset({
    "preset", "name", "out", "resume", "init_from", "max_iterations", "max_minutes", "torch_threads",
    "export_onnx", "verbose", "env.num_worlds", "env.device", "env.motion_root", "env.capture_graph",
    "env.fast_reset", "env.sim.use_graph", "env.sim.per_world_model", "train.max_iterations",
    "train.save_interval", "train.device", "train.experiment_name", "train.tf32", "train.bf16",
    "train.sync_free_update", "train.fused_adam", "train.torch_compile_mode", "train.sync_free_collection",
    "train.cuda_graph_update",
})  # fmt: skip


def config_changes(stored: dict, run: dict) -> list[str]:
    """What ``run`` (a RunConfig as a dict) sets differently from ``stored``, the config a checkpoint was
    trained with: one ``"key: <stored> in the checkpoint, <run> here"`` per differing leaf. Seeds, the
    bookkeeping above and derived fields (``env.rewards.dt``: their sources say it) are left out, and so
    are keys one side lacks (a checkpoint older than the field)."""
    skip = _BOOKKEEPING | frozenset(cc.derived_fields(RunConfig()))

    def walk(old: dict, new: dict, prefix: str) -> list[str]:
        out = []
        for key, value in new.items():
            path = prefix + key
            if path in skip or key == "seed" or key not in old:
                continue
            if isinstance(value, dict) and isinstance(old[key], dict):
                out += walk(old[key], value, path + ".")
            elif old[key] != value:
                out.append(f"{path}: {old[key]!r} in the checkpoint, {value!r} here")
        return out

    return walk(stored, run, "")


def print_config_changes(source: dict, cfg: RunConfig, tc: TrainConfig, limit: int = 12) -> None:
    """Name what this run changes from the config its --resume / --init_from checkpoint trained with."""
    changes = config_changes(source.get("config") or {}, cc.to_dict(replace(cfg, train=tc)))
    if changes:
        more = [f"... and {len(changes) - limit} more"] if len(changes) > limit else []
        flag = "--resume" if cfg.resume else "--init_from"
        lines = "\n  ".join(changes[:limit] + more)
        print(f"note: this run's config differs from the one its {flag} checkpoint trained with:\n  {lines}")


def train(cfg: RunConfig) -> Path:
    """Run training; returns the run folder (config.json, TensorBoard logs, model_*.pt, policy.onnx)."""
    import torch

    from fast_warp import distributed
    from fast_warp.training.checkpoint import CheckpointError, load_checkpoint, slim_checkpoint
    from fast_warp.training.onnx_export import export_policy_onnx
    from fast_warp.training.ppo import FastRunner, build_train_cfg

    tc = cfg.train if cfg.max_iterations is None else replace(cfg.train, max_iterations=cfg.max_iterations)
    source = None  # the checkpoint to start from, loaded once (gate widths, then --init_from's weights)
    if cfg.init_from or cfg.resume:
        with user_errors(PROG):
            source = load_checkpoint(cfg.init_from or cfg.resume)
        tc = keep_gate_widths(tc, source)
    if cfg.torch_threads > 0:
        torch.set_num_threads(cfg.torch_threads)
    # torchrun (WORLD_SIZE > 1): process group up; this rank's worlds (num_worlds is the total), device, seeds
    dctx = distributed.init_from_env(cfg.env)
    main_rank = dctx is None or dctx.is_main
    if source is not None and main_rank:  # e.g. a reward the checkpoint never trained on: said, not refused
        print_config_changes(source, cfg, tc)
    rank_env, rank_tc = (cfg.env, tc) if dctx is None else dctx.localize(cfg.env, tc)
    torch.manual_seed(rank_tc.seed)
    env = make_env(rank_env)  # before the run folder, so a bad env config leaves no empty run behind
    if dctx is not None:
        dctx.attach(env)  # adaptive sampling from the failure statistics of all ranks
    run_dir = Path(cfg.out) / f"{time.strftime('%Y%m%d_%H%M%S')}_{cfg.name}"
    if main_rank:  # config.json keeps the user's config (total worlds, base seeds)
        run_dir = new_run_dir(cfg.out, cfg.name)
        cc.save_json(replace(cfg, train=tc), run_dir / "config.json")
    if dctx is not None:
        run_dir = dctx.broadcast(run_dir)  # rank 0's folder; the other ranks write nothing
        dctx.write_info(run_dir, rank_env.num_worlds)
    device = rank_tc.device or str(env.device)
    runner = (FastRunner if dctx is None else distributed.DistributedRunner)(
        env, build_train_cfg(tc), log_dir=str(run_dir), device=device,
        run_config=cc.to_dict(replace(cfg, train=tc)), obs_layouts=env.obs_layouts, verbose=cfg.verbose,
    )  # fmt: skip
    runner.logger.git_status_repos = [__file__]  # our repo's diff (rsl-rl is a pip install, not a repo)
    n_params = sum(p.numel() for p in runner.alg.get_policy().parameters())
    if main_rank:
        print(f"run {run_dir}\nenv {env}\npreset {cfg.preset}, device {device}, actor params {n_params:,}")
    if cfg.resume:
        try:
            runner.load(cfg.resume)
        except (CheckpointError, RuntimeError, ValueError) as e:  # another architecture, preset or motion set
            if main_rank:
                shutil.rmtree(run_dir, ignore_errors=True)  # the run never started: leave no folder behind
            # torch's state_dict errors: the headline and the first mismatch (a key or a shape)
            detail = ": ".join(str(e).split("\n\t")[:2]) if "state_dict" in str(e) else str(e)
            fail(PROG, f"--resume {cfg.resume} does not fit this run ({detail}); resume with the same "
                       "--preset and model sizes")  # fmt: skip
        print(f"resumed from {cfg.resume} at iteration {runner.current_learning_iteration}")
    if cfg.init_from:
        from fast_warp.training.layout_transfer import LayoutTransferError

        try:
            dropped = runner.warm_start(source)
        except (CheckpointError, LayoutTransferError, RuntimeError, ValueError) as e:
            if main_rank:
                shutil.rmtree(run_dir, ignore_errors=True)
            fail(PROG, f"--init_from {cfg.init_from} does not fit this run: {e}")
        if main_rank:
            cut = f", dropped inputs {', '.join(dropped)}" if dropped else ""
            print(f"warm start from {cfg.init_from} (iteration {runner.current_learning_iteration - 1}){cut}")
    max_s = None if cfg.max_minutes is None else 60.0 * cfg.max_minutes
    if tc.max_iterations == 0:  # --init_from alone: the carried-over policy at the source's iteration
        runner.current_learning_iteration -= 1
        if main_rank:
            # a warm-start product (no Adam moments, no sampler state): continue it with --init_from
            # or --resume, which both start Adam and the sampler afresh
            path = run_dir / f"model_{runner.current_learning_iteration}.pt"
            runner.save(str(path))
            slim_checkpoint(path, path, half=False)
            print(f"checkpoint      {path} (no training)")
    else:
        runner.learn(tc.max_iterations, init_at_random_ep_len=tc.init_at_random_ep_len, max_seconds=max_s)
        # stopped by SIGTERM/SIGINT: its checkpoint is written; no export, the signal's exit code
        runner.exit_if_stopped(f"continue with --resume {runner.last_checkpoint}")
    if cfg.export_onnx and main_rank:
        meta = {"run": run_dir.name, "checkpoint": Path(runner.last_checkpoint or "").name,
                "actor_obs": cfg.env.actor_obs, "com_obs": str(cfg.env.com_aware).lower()}  # fmt: skip
        path = export_policy_onnx(
            runner.alg.get_policy(),
            run_dir / "policy.onnx",
            obs_layout=env.obs_layouts["policy"],
            extra_metadata=meta,
        )
        print(f"onnx            {path}")
    if dctx is not None:
        dctx.close()
    return run_dir


def main(argv: list[str] | None = None) -> None:
    cfg = parse(argv)
    check_args(cfg)
    train(cfg)


if __name__ == "__main__":
    main()
