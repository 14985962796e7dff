"""Fast adaptation of a pretrained tracking policy to new motions (FAST, docs/adaptation.md).

    python -m fast_warp.adapt                        # FAST: bundled base.pt -> bundled lowq motions
    python -m fast_warp.adapt --variant all          # all seven variants, same budget and seed, + table
    python -m fast_warp.adapt --base CKPT --motions TARGET [--source SOURCE] [--variant V] [--budget N]
    python -m fast_warp.adapt --variant all --resume true --out DIR   # finish an interrupted comparison

Every variant trains on the target motions for the same number of PPO iterations from the same seed.
Target performance and retention on the source motions are measured before (the base) and after with
``fast_warp.eval``'s batched evaluator: one world per clip from its first frame, no randomisation or
observation noise, the ``--eval_protocol`` terminations; the paper's Succ, E_mpjpe, E_mpkpe, E_vel, Slip,
E_mpd and frames tracked (docs/evaluation.md).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import torch

from fast_warp.cli_errors import user_errors
from fast_warp.config_cli import from_dict, parse_args, to_dict
from fast_warp.env.config import EnvConfig
from fast_warp.env.tracking import TrackingEnv
from fast_warp.eval.metrics import MotionSetResult, summarize
from fast_warp.eval.policies import TorchPolicy
from fast_warp.eval.protocols import PROTOCOLS
from fast_warp.eval.report import markdown_table, plot_curves, plot_radar, write_per_motion_csv
from fast_warp.eval.rollout_runner import eval_env_config, evaluate_in_env
from fast_warp.motions.format import ARRAY_FIELDS, Motion
from fast_warp.motions.sets import load_motions, motion_set_label
from fast_warp.training.checkpoint import load_checkpoint
from fast_warp.training.fast_ppo import VARIANTS, AdaptConfig
from fast_warp.training.ppo import FastRunner, TrainConfig, build_train_cfg, train_preset
from fast_warp.training.safe_classes import resolve_allowed

BUNDLED_BASE = Path(__file__).resolve().parent / "data" / "checkpoints" / "base.pt"
OBS_GROUPS = {"actor": ["policy"], "critic": ["critic"]}
EVAL_METRICS = ("mpjpe", "mpkpe", "vel", "slip", "mpd")
PRESETS = {  # per preset: training worlds, evaluation worlds (at most one per clip), PPO iterations
    "cpu": {"num_worlds": 64, "eval_worlds": 16, "budget": 10},
    "gpu": {"num_worlds": 4096, "eval_worlds": 1024, "budget": 500},
}


@dataclass
class AdaptRun(AdaptConfig):
    """Command line of ``python -m fast_warp.adapt`` (the method settings come from AdaptConfig)."""

    variant: str = "fast"  # one of frozen, scratch, finetune, residual, parseval, kl, fast; a comma list; all
    budget: int | None = None  # PPO iterations per variant; none: the preset's
    base: str | None = None  # pretraining checkpoint; none: the bundled base.pt
    motions: str = "bundled:lowq"  # target motions: file, folder or bundled:NAME
    source: str = "bundled:stable"  # source motions, for retention
    preset: Literal["cpu", "gpu"] = "cpu"  # sizes below default to the preset's
    num_worlds: int | None = None  # training worlds
    eval_worlds: int | None = None  # evaluation worlds per batch (at most one per clip)
    eval_steps: int | None = None  # evaluate the first N policy steps of every clip; none: whole clips
    eval_protocol: str = "train"  # evaluation terminations (fast_warp.eval.protocols)
    learning_rate: float | None = None  # initial PPO LR; none: the base run's final (adaptive) LR
    device: str | None = None  # none: CUDA when available, else CPU
    out: str = "logs/adapt"  # output folder
    resume: bool = False  # keep the variants already in OUT/results.json (same settings), run the rest


# --------------------------------------------------------------------------------- evaluation
def eval_motions(spec: str, steps: int | None, motion_root: str | None = None) -> list[Motion]:
    """The motions of ``spec`` for the evaluation env; with ``steps``, every clip cut to its first
    ``steps`` policy steps (``steps + 1`` frames)."""
    motions = load_motions(spec, motion_root)
    if steps is None:
        return motions
    out = []
    for m in motions:
        n = min(m.num_frames, steps + 1)
        cut = dataclasses.replace(m, **{f: getattr(m, f)[:n] for f in ARRAY_FIELDS})
        cut.preprocessing = [*m.preprocessing, f"adapt: first {n} frames"]
        out.append(cut)
    return out


class MotionSetEvaluator:
    """``fast_warp.eval``'s batched evaluation of one motion set: one world per clip from its first frame
    (batches of at most ``max_worlds``), no randomisation or observation noise, the adaptive sampler off,
    ``protocol``'s terminations. The env is built once; every policy starts from the same states."""

    def __init__(
        self, base_cfg: EnvConfig, motions: list[Motion], label: str, protocol: str, max_worlds: int
    ):
        cfg = eval_env_config(
            base_cfg, label, protocol, max(1, min(max_worlds, len(motions))), base_cfg.device
        )
        self.env, self.label, self.protocol = TrackingEnv(cfg, motions), label, protocol

    def __call__(self, policy: torch.nn.Module, method: str) -> MotionSetResult:
        res = evaluate_in_env(TorchPolicy(policy, method), self.env)
        return summarize(res.per_motion, res.names, res.frames_total, method, self.label, self.protocol)


def result_line(r: MotionSetResult) -> str:
    m = r.mean
    return (
        f"Succ {r.succ:6.2f} %  E_mpjpe {m['mpjpe']:.3f}  E_mpkpe {m['mpkpe']:.3f}  E_vel {m['vel']:.3f}  "
        f"Slip {m['slip']:.3f}  E_mpd {m['mpd']:.3f}  frames {r.frames_tracked}/{r.frames_total}"
    )


# --------------------------------------------------------------------------------- models
def base_configs(data: dict, preset: str) -> tuple[TrainConfig, EnvConfig]:
    """The pretraining TrainConfig/EnvConfig stored in a checkpoint (the preset's if absent)."""
    cfg = data.get("config") or {}
    train = from_dict(TrainConfig, cfg["train"], strict=False) if "train" in cfg else train_preset(preset)
    env = from_dict(EnvConfig, cfg["env"], strict=False) if "env" in cfg else EnvConfig()
    return train, env


def base_policy(env: TrackingEnv, train: TrainConfig, data: dict) -> torch.nn.Module:
    """The pretrained actor, in eval mode, from a loaded checkpoint."""
    actor_class, actor_cfg = resolve_allowed(build_train_cfg(train)["actor"], "base actor config")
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
        log_grad_norms=adapt.is_residual,  # per-term gradient norms, first minibatch of each update
    )
    if adapt.is_residual:
        cfg["actor"] = {
            "class_name": "fast_warp.training.residual:ResidualModel",
            "base_cfg": cfg["actor"],
            "base_checkpoint": str(base_path),
            "hidden_dims": list(adapt.residual_hidden_dims),
            "activation": "elu",
            "parseval_scale": adapt.parseval_scale,
            "std_mode": adapt.std_mode,
            "init": adapt.init(),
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
    """Markdown table in the paper's layout: per variant, target and source Succ (%), E_mpjpe, E_mpkpe,
    E_vel, Slip, E_mpd (mean ± std over motions) and frames tracked, before (base) and after."""
    results = [r[split] for r in rows for split in ("target", "source")]
    return markdown_table([r if isinstance(r, MotionSetResult) else MotionSetResult(**r) for r in results],
                          EVAL_METRICS)  # fmt: skip


def parse_variants(spec: str) -> tuple[str, ...]:
    """``all`` or a comma list of VARIANTS, in the given order, each once."""
    if spec == "all":
        return VARIANTS
    names = tuple(dict.fromkeys(v.strip() for v in spec.split(",") if v.strip()))
    unknown = [v for v in names if v not in VARIANTS]
    if unknown or not names:
        raise SystemExit(f"--variant {spec!r}: expected all or a comma list of {', '.join(VARIANTS)}")
    return names


# Flags that decide what a row measured (besides the resolved sizes, base file and device in run_settings).
RESUME_KEYS = ("motions", "source", "preset", "eval_steps", "eval_protocol", "learning_rate", "seed",
               "parseval_coef", "parseval_scale", "kl_coef", "residual_hidden_dims")  # fmt: skip


def run_settings(args: AdaptRun, budget: int, base_path: str, device: torch.device) -> dict:
    """Everything a row of results.json depends on, resolved: ``--resume`` reuses rows only if equal."""
    preset, now = PRESETS[args.preset], to_dict(args)
    return {
        **{k: now[k] for k in RESUME_KEYS},
        "budget": budget,
        "num_worlds": args.num_worlds or preset["num_worlds"],
        "eval_worlds": args.eval_worlds or preset["eval_worlds"],
        "base_sha256": hashlib.sha256(Path(base_path).read_bytes()).hexdigest(),
        "device": device.type,  # CPU and CUDA physics differ in the last digits, which decide edge clips
    }


def resumed_rows(args: AdaptRun, settings: dict, path: Path) -> list[dict]:
    """Rows of an earlier run in ``path`` (results.json) with the same settings; [] if there is none."""
    if not args.resume or not path.exists():
        return []
    try:
        saved = json.loads(path.read_text())
        old, rows = saved["settings"], list(saved["rows"])
        names = [r["variant"] for r in rows]
        known = names[:1] == ["base (before)"] and set(names[1:]) <= set(VARIANTS)
        if not known or len(set(names)) < len(names):
            raise ValueError(f"unexpected rows {names}")
        for r in rows:
            for split in ("target", "source"):
                r[split] = MotionSetResult(**r[split])
    except (ValueError, KeyError, TypeError, AttributeError) as e:
        raise SystemExit(f"--resume: {path} is not a results file of fast_warp.adapt ({e!r})") from e
    wrong = [f"{k}: {old.get(k)!r} there, {v!r} now" for k, v in settings.items() if old.get(k) != v]
    if wrong:
        raise SystemExit(f"--resume: {path} was made with other settings ({'; '.join(wrong)})")
    return rows


def run(args: AdaptRun) -> list[dict]:
    preset = PRESETS[args.preset]
    variants = parse_variants(args.variant)
    base_path = str(args.base or BUNDLED_BASE)
    if args.budget is not None and args.budget < 1:  # before loading anything: an unadapted row is no result
        raise SystemExit(f"python -m fast_warp.adapt: error: --budget {args.budget}: must be >= 1")
    with user_errors("python -m fast_warp.adapt"):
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
    if args.eval_protocol not in PROTOCOLS:
        raise SystemExit(f"--eval_protocol {args.eval_protocol!r}: choose one of {', '.join(PROTOCOLS)}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    # fast_warp.eval's evaluation of the target (adaptation) and source (retention) sets, with the base
    # run's env settings (CoM terms, gains) and the evaluation physics.
    evaluators = {
        split: MotionSetEvaluator(
            env_cfg,
            eval_motions(spec, args.eval_steps, env_cfg.motion_root),
            f"{split} {motion_set_label(spec)}",
            args.eval_protocol,
            args.eval_worlds or preset["eval_worlds"],
        )
        for split, spec in (("target", args.motions), ("source", args.source))
    }

    def measure(policy: torch.nn.Module, method: str) -> dict[str, MotionSetResult]:
        return {split: evaluate(policy, method) for split, evaluate in evaluators.items()}

    def report(name: str, res: dict[str, MotionSetResult]) -> None:
        print(f"{name:14s}target {result_line(res['target'])}\n{'':14s}source {result_line(res['source'])}")

    budget = args.budget if args.budget is not None else preset["budget"]
    settings = run_settings(args, budget, base_path, evaluators["target"].env.device)
    rows = resumed_rows(args, settings, out / "results.json")
    done = {r["variant"] for r in rows}
    if done:
        print(f"resuming {out / 'results.json'}: keeping {', '.join(sorted(done))}")
    env = TrackingEnv(train_cfg)
    if "base (before)" not in done:
        before = measure(base_policy(env, train, data), "base (before)")
        rows = [{"variant": "base (before)", **before}, *rows]
        write_results(args, settings, rows, out / "results.json")  # after every new row: resumable
    before = {split: rows[0][split] for split in ("target", "source")}
    report("base (before)", before)
    for variant in variants:
        if variant in done:
            report(variant, next(r for r in rows if r["variant"] == variant))
            continue
        method = {f.name: getattr(args, f.name) for f in dataclasses.fields(AdaptConfig)}
        adapt = AdaptConfig(**{**method, "variant": variant, "budget": budget})
        start = time.time()
        if variant == "frozen":
            after, ckpt = {k: dataclasses.replace(v, method=variant) for k, v in before.items()}, base_path
        else:
            env = TrackingEnv(train_cfg)  # fresh: the adaptive sampler must not carry another variant's stats
            shutil.rmtree(out / variant, ignore_errors=True)  # an interrupted attempt's logs and checkpoints
            runner = adapt_variant(env, train, adapt, base_path, out / variant)
            ckpt = str(out / variant / "adapted.pt")
            runner.save(ckpt)
            after = measure(runner.alg.get_policy().eval(), variant)
        rows.append({"variant": variant, **after, "checkpoint": ckpt, "wall_s": time.time() - start})
        report(variant, after)
        write_results(args, settings, rows, out / "results.json")
    table = comparison_table(rows)
    (out / "comparison.md").write_text(table + "\n")
    write_per_motion_csv([r[split] for r in rows for split in ("target", "source")], out / "per_motion.csv")
    if len(rows) > 2:  # several variants: the paper's adaptation-vs-retention radar and the curves
        plot_radar({r["variant"]: r["target"] for r in rows}, {r["variant"]: r["source"] for r in rows},
                   out / "radar.png")  # fmt: skip
        runs = {r["variant"]: out / r["variant"] for r in rows[1:] if (out / r["variant"]).is_dir()}
        if runs:
            plot_curves(runs, "Episode/success_rate", out / "curves_success.png", "success rate (smoothed)")
    print(table)
    return rows


def write_results(args: AdaptRun, settings: dict, rows: list[dict], path: Path) -> None:
    """results.json (atomically): base first, then VARIANTS' order; ``args`` are the latest call's (the
    rows may come from several ``--resume`` calls), ``settings`` what every row was measured with."""
    rows.sort(key=lambda r: -1 if r["variant"] == "base (before)" else VARIANTS.index(r["variant"]))
    serial = [{k: v.to_dict() if isinstance(v, MotionSetResult) else v for k, v in r.items()} for r in rows]
    saved = {"args": to_dict(args), "settings": settings, "rows": serial}
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(saved, indent=2, default=_json_default) + "\n")
    tmp.replace(path)


def _json_default(x):
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def main(argv: list[str] | None = None) -> None:
    run(parse_args(AdaptRun(), argv, description=__doc__, prog="python -m fast_warp.adapt"))


if __name__ == "__main__":
    main()
