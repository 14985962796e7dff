"""Fast adaptation of a pretrained tracking policy to new motions (FAST, docs/adaptation.md).

    python -m fast_warp.adapt                        # FAST: bundled base.pt -> bundled lowq motions
    python -m fast_warp.adapt --variant all          # all seven variants, same budget and seed, + table
    python -m fast_warp.adapt --base CKPT --motions TARGET [--source SOURCE] [--variant V] [--budget N]

Every variant trains on the target motions for the same number of PPO iterations from the same seed.
Target performance and retention on the source motions are measured before (the base) and after, by a
deterministic rollout from a reset, without domain randomisation or observation noise.
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import torch
from rsl_rl.utils import resolve_class

from fast_warp.config_cli import from_dict, parse_args, to_dict
from fast_warp.env.config import EnvConfig
from fast_warp.env.tracking import TrackingEnv
from fast_warp.training.checkpoint import load_checkpoint
from fast_warp.training.fast_ppo import VARIANTS, AdaptConfig
from fast_warp.training.ppo import FastRunner, TrainConfig, build_train_cfg, train_preset

BUNDLED_BASE = Path(__file__).resolve().parent / "data" / "checkpoints" / "base.pt"
OBS_GROUPS = {"actor": ["policy"], "critic": ["critic"]}
PRESETS = {  # per preset: training worlds, evaluation worlds, PPO iterations per variant
    "cpu": {"num_worlds": 64, "eval_worlds": 16, "budget": 10},
    "gpu": {"num_worlds": 4096, "eval_worlds": 1024, "budget": 500},
}


@dataclass
class AdaptRun(AdaptConfig):
    """Command line of ``python -m fast_warp.adapt`` (the method settings come from AdaptConfig)."""

    variant: Literal["frozen", "scratch", "finetune", "residual", "parseval", "kl", "fast", "all"] = "fast"
    budget: int | None = None  # PPO iterations per variant; none: the preset's
    base: str | None = None  # pretraining checkpoint; none: the bundled base.pt
    motions: str = "bundled:lowq"  # target motions: file, folder or bundled:NAME
    source: str = "bundled:stable"  # source motions, for retention
    preset: Literal["cpu", "gpu"] = "cpu"  # sizes below default to the preset's
    num_worlds: int | None = None  # training worlds
    eval_worlds: int | None = None  # evaluation worlds per motion set
    eval_steps: int | None = None  # evaluation rollout length; none: one full episode
    learning_rate: float | None = None  # initial PPO LR; none: the base run's final (adaptive) LR
    device: str | None = None  # none: CUDA when available, else CPU
    out: str = "logs/adapt"  # output folder


# --------------------------------------------------------------------------------- evaluation
@torch.no_grad()
def evaluate(env: TrackingEnv, policy: torch.nn.Module, steps: int | None = None) -> dict[str, float]:
    """Deterministic rollout of every world's first episode from a reset, for at most ``steps`` steps.

    A world succeeds unless its episode ends by a failure termination (time-outs, the clip's end and
    still running at the end of the window all count as success). Length and return are of that episode.
    """
    steps = steps or int(env.max_episode_length)
    obs = env.reset()
    n = env.num_envs
    alive = torch.ones(n, dtype=torch.bool, device=env.device)
    failed = torch.zeros_like(alive)
    length = torch.zeros(n, device=env.device)
    ret = torch.zeros(n, device=env.device)
    for _ in range(steps):
        obs, rewards, dones, extras = env.step(policy(obs.to(env.device)))
        ret += rewards * alive
        length += alive
        ended = alive & dones.bool()
        failed |= ended & ~extras["time_outs"].bool()
        alive &= ~ended
        if not alive.any():
            break
    return {
        "success_rate": 1.0 - failed.float().mean().item(),
        "episode_length": length.mean().item(),
        "episode_return": ret.mean().item(),
    }


# --------------------------------------------------------------------------------- models
def base_configs(data: dict, preset: str) -> tuple[TrainConfig, EnvConfig]:
    """The pretraining TrainConfig/EnvConfig stored in a checkpoint (the preset's if absent)."""
    cfg = data.get("config") or {}
    train = from_dict(TrainConfig, cfg["train"], strict=False) if "train" in cfg else train_preset(preset)
    env = from_dict(EnvConfig, cfg["env"], strict=False) if "env" in cfg else EnvConfig()
    return train, env


def base_policy(env: TrackingEnv, train: TrainConfig, data: dict) -> torch.nn.Module:
    """The pretrained actor, in eval mode, from a loaded checkpoint."""
    actor_class, actor_cfg = resolve_class(build_train_cfg(train)["actor"])
    actor = actor_class(env.get_observations(), OBS_GROUPS, "actor", env.num_actions, **actor_cfg)
    actor.load_state_dict(data["actor_state_dict"])
    return actor.to(env.device).eval()


def variant_train_cfg(train: TrainConfig, adapt: AdaptConfig, base_path: str) -> dict:
    """rsl-rl train_cfg of one variant: AdaptPPO with its (λ_p, λ_k), and the residual actor if any."""
    cfg = build_train_cfg(dataclasses.replace(train, seed=adapt.seed))
    parseval_coef, kl_coef = adapt.coefs()
    cfg["algorithm"].update(
        class_name="fast_warp.training.fast_ppo:AdaptPPO",
        parseval_coef=parseval_coef,
        parseval_scale=adapt.parseval_scale,
        kl_coef=kl_coef,
    )
    if adapt.is_residual:
        cfg["actor"] = {
            "class_name": "fast_warp.training.residual:ResidualModel",
            "base_cfg": cfg["actor"],
            "base_checkpoint": str(base_path),
            "hidden_dims": list(adapt.residual_hidden_dims),
            "activation": "elu",
            "parseval_scale": adapt.parseval_scale,
        }
    cfg["save_interval"] = max(1, adapt.budget)
    cfg["experiment_name"] = f"adapt_{adapt.variant}"
    return cfg


def adapt_variant(
    env: TrackingEnv, train: TrainConfig, adapt: AdaptConfig, base_path: str, log_dir: Path | None
) -> FastRunner:
    """Train one (non-frozen) variant on ``env``; returns the runner (policy: runner.alg.get_policy())."""
    torch.manual_seed(adapt.seed)  # same network init for every variant
    cfg = variant_train_cfg(train, adapt, base_path)
    run_config = {"adapt": to_dict(adapt), "train": to_dict(train), "env": to_dict(env.cfg), "train_cfg": cfg}
    runner = FastRunner(
        env, cfg, str(log_dir) if log_dir else None, str(env.device), run_config, env.obs_layouts
    )
    if adapt.variant != "scratch":  # critic from the pretrained one (+ the whole actor for finetune)
        runner.load(base_path, load_cfg={"critic": True, "actor": adapt.variant == "finetune"})
    torch.manual_seed(adapt.seed)  # load() restores the checkpoint's RNG: re-seed the rollouts
    env.reset()
    runner.learn(adapt.budget)
    return runner


# --------------------------------------------------------------------------------- CLI
def comparison_table(rows: list[dict]) -> str:
    """Markdown table: target and source metrics before (base) and after adaptation."""
    keys = [
        (split, k)
        for split in ("target", "source")
        for k in ("success_rate", "episode_length", "episode_return")
    ]
    head = "| variant | " + " | ".join(f"{split} {k.replace('_', ' ')}" for split, k in keys) + " |"
    lines = [head, "|---" * (len(keys) + 1) + "|"]
    for r in rows:
        lines.append(f"| {r['variant']} | " + " | ".join(f"{r[split][k]:.3f}" for split, k in keys) + " |")
    return "\n".join(lines)


def run(args: AdaptRun) -> list[dict]:
    preset = PRESETS[args.preset]
    base_path = str(args.base or BUNDLED_BASE)
    data = load_checkpoint(base_path)
    train, env_cfg = base_configs(data, args.preset)
    # Adam's first steps have size ~LR whatever the gradient: at the pretraining's initial 1e-3 they would
    # knock a zero-initialised residual far from the base before the adaptive schedule reacts.
    lr = args.learning_rate or data["optimizer_state_dict"]["param_groups"][0]["lr"]
    train = dataclasses.replace(train, learning_rate=lr)
    env_cfg = dataclasses.replace(env_cfg, device=args.device or env_cfg.device, seed=args.seed)
    if args.preset == "cpu":
        torch.set_num_threads(1)  # fastest for small models on a shared CPU (as fast_warp.train)
    train_cfg = dataclasses.replace(
        env_cfg, motions=args.motions, num_worlds=args.num_worlds or preset["num_worlds"]
    )
    # Evaluation physics (no randomisation/noise), uniform reset sampling that does not learn from the
    # evaluation's failures, and a fresh env per measurement: every policy sees the same initial states.
    eval_cfg = dataclasses.replace(
        env_cfg,
        num_worlds=args.eval_worlds or preset["eval_worlds"],
        randomize=False,
        obs_noise=False,
        sampler=dataclasses.replace(env_cfg.sampler, enabled=False),
    )

    def measure(policy: torch.nn.Module) -> dict[str, dict[str, float]]:
        sets = {"target": args.motions, "source": args.source}
        return {
            name: evaluate(TrackingEnv(dataclasses.replace(eval_cfg, motions=m)), policy, args.eval_steps)
            for name, m in sets.items()
        }

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    env = TrackingEnv(train_cfg)
    before = measure(base_policy(env, train, data))
    print(f"base    target {before['target']}\n        source {before['source']}")
    rows = [{"variant": "base (before)", **before}]
    variants = VARIANTS if args.variant == "all" else (args.variant,)
    budget = args.budget if args.budget is not None else preset["budget"]
    for variant in variants:
        settings = {f.name: getattr(args, f.name) for f in dataclasses.fields(AdaptConfig)}
        adapt = AdaptConfig(**{**settings, "variant": variant, "budget": budget})
        start = time.time()
        if variant == "frozen":
            after, ckpt = before, base_path
        else:
            env = TrackingEnv(train_cfg)  # fresh: the adaptive sampler must not carry another variant's stats
            runner = adapt_variant(env, train, adapt, base_path, out / variant)
            ckpt = str(out / variant / "adapted.pt")
            runner.save(ckpt)
            after = measure(runner.alg.get_policy().eval())
        rows.append({"variant": variant, **after, "checkpoint": ckpt, "wall_s": time.time() - start})
        print(f"{variant:8s}target {after['target']}\n        source {after['source']}")
    table = comparison_table(rows)
    (out / "results.json").write_text(json.dumps({"args": to_dict(args), "rows": rows}, indent=2) + "\n")
    (out / "comparison.md").write_text(table + "\n")
    print(table)
    return rows


def main(argv: list[str] | None = None) -> None:
    run(parse_args(AdaptRun(), argv, description=__doc__, prog="python -m fast_warp.adapt"))


if __name__ == "__main__":
    main()
