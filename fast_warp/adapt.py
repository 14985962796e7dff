"""Fast adaptation of a pretrained tracking policy to new motions (FAST, docs/adaptation.md).

    python -m fast_warp.adapt                        # FAST: bundled base.pt -> bundled lowq motions
    python -m fast_warp.adapt --variant all          # all seven variants, same budget and seed, + table
    python -m fast_warp.adapt --base CKPT --motions TARGET [--source SOURCE] [--variant V] [--budget N]
    python -m fast_warp.adapt --variant all --resume true --out DIR   # finish an interrupted comparison
    python -m fast_warp.adapt --variant all --seeds 0,1,2              # mean ± std over seeds
    python -m fast_warp.adapt --variant kl --sweep kl_coef=1e-4,1e-3,1e-2,1e-1,1,10 --out DIR  # + pareto.png
    python -m fast_warp.adapt --variant fast,residual --eval_interval 10  # + target success vs iteration
    python -m fast_warp.adapt --variant all --seeds 1 --max_minutes 9 --resume true --out PART1  # a part
    python -m fast_warp.adapt --merge PART0,PART1,PART2 --out DIR      # the parts as one comparison

Every variant trains on the target motions for the same number of PPO iterations from the same seed.
Target performance and retention on the source motions are measured before (the base) and after with
``fast_warp.eval``'s batched evaluator: one world per clip from its first frame, no randomisation or
observation noise, the ``--eval_protocol`` terminations; the paper's Succ, E_mpjpe, E_mpkpe, E_vel, Slip,
E_mpd and frames tracked (docs/evaluation.md).
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import numpy as np

from fast_warp.adapt_eval import (
    MotionSetEvaluator,
    curve_point,
    eval_motions,
    periodic_eval,
    result_line,
)
from fast_warp.adapt_report import (
    BASE_ROW,
    regulariser_stats,
    row_order,
    run_name,
    write_outputs,
)
from fast_warp.cli_errors import fail, user_errors
from fast_warp.config_cli import from_dict, parse_args, to_dict
from fast_warp.training.adapt_config import (
    ALL_VARIANTS,
    PAPER_COEFS,
    RESIDUAL_VARIANTS,
    RETAIN_COEFS,
    STD_MODES,
    VARIANTS,
    AdaptConfig,
)
from fast_warp.training.config import ENV_PRESETS, OBS_GROUPS, TrainConfig, train_preset

# torch, rsl-rl, the env and the evaluator load in the functions that use them, after the arguments parse:
# ``--help`` and a refused flag answer in well under a second (as fast_warp.train).
if TYPE_CHECKING:
    import torch

    from fast_warp.env.config import EnvConfig
    from fast_warp.env.tracking import TrackingEnv
    from fast_warp.training.ppo import FastRunner

BUNDLED_BASE = Path(__file__).resolve().parent / "data" / "checkpoints" / "base.pt"
# Per preset: training worlds (as pretraining), evaluation worlds (at most one per clip), PPO iterations.
# The gpu budget is that of every GPU comparison in BENCHMARKS.md (50 iterations, 4.9 M env steps at 4096
# worlds; the paper states none).
PRESET_SIZES = {
    "cpu": {"num_worlds": ENV_PRESETS["cpu"]["num_worlds"], "eval_worlds": 16, "budget": 10},
    "gpu": {"num_worlds": ENV_PRESETS["gpu"]["num_worlds"], "eval_worlds": 1024, "budget": 50},
}
# --coefficients: (λ_p, λ_k) when --parseval_coef / --kl_coef are not given. "paper" (the default): the
# paper's table (PAPER_COEFS says why it is the default); "retain": λ_k = 0.1, where the KL term binds and
# the source's joint error stays closest to the base's (RETAIN_COEFS).
COEF_PRESETS = {"paper": dict(PAPER_COEFS), "retain": dict(RETAIN_COEFS)}
# A preset name of earlier versions, refused with what it became (its results resume with the new name).
RENAMED_PRESETS = {"measured": "retain"}
# --sweep FIELD=...: the AdaptConfig fields a sweep may vary, their aliases, and the variants they act on.
SWEEP_FIELDS = {
    "kl_coef": ("kl", "fast"),
    "parseval_coef": ("parseval", "fast"),
    "std_mode": RESIDUAL_VARIANTS,
}
SWEEP_ALIASES = {"kl": "kl_coef", "parseval": "parseval_coef"}


@dataclass
class AdaptRun(AdaptConfig):
    """Command line of ``python -m fast_warp.adapt`` (the method settings come from AdaptConfig)."""

    # frozen, scratch, finetune, residual, parseval, kl, fast, residual_orth; a comma list; all (the first 7)
    variant: str = "fast"
    parseval_coef: float | None = None  # λ_p; none: the --coefficients preset's
    kl_coef: float | None = None  # λ_k; none: the --coefficients preset's
    std_mode: Literal["base", "shared", "learned"] = "base"  # residual std: frozen base's, shared, learned
    # residual hidden-layer init: auto (standard for residual, kl; orthogonal for parseval, fast), orthogonal,
    # standard; the last layer is always zero
    residual_init: Literal["auto", "orthogonal", "standard"] = "auto"
    coefficients: str = "paper"  # (λ_p, λ_k) not given: paper (1e-7, 1e-4) or retain (1e-7, 0.1)
    seeds: tuple[int, ...] | None = None  # run every variant with each seed (comma list); none: --seed
    # FIELD=V1,V2,...: one run of --variant per value (and seed); FIELD kl_coef (alias kl), parseval_coef
    # (alias parseval) or std_mode; writes pareto.png
    sweep: str | None = None
    budget: int | None = None  # PPO iterations per variant; none: the preset's (cpu 10, gpu 50)
    base: str | None = None  # pretraining checkpoint; none: the bundled base.pt
    motions: str = "bundled:lowq"  # target motions: file, folder, bundled:NAME, corpus:NAME or a corpus .yaml
    source: str = "bundled:stable"  # source motions, for retention
    # where a corpus's (corpus:NAME, .yaml) relative paths start; none: $FAST_WARP_MOTIONS or the base's
    # stored folder, whichever exists here (in that order)
    motion_root: str | None = None
    preset: Literal["cpu", "gpu"] = "cpu"  # sizes below default to the preset's
    num_worlds: int | None = None  # training worlds
    eval_worlds: int | None = None  # evaluation worlds per batch (at most one per clip)
    eval_steps: int | None = None  # evaluate the first N policy steps of every clip; none: whole clips
    # cut clips longer than S seconds into S-second segments, one world each from the reference state (a
    # clip succeeds when all its segments do); none: whole clips from frame 0
    eval_segment_s: float | None = None
    eval_protocol: str = "train"  # evaluation terminations (fast_warp.eval.protocols)
    # evaluate with MuJoCo-Warp's deterministic mode (sim.deterministic); on an H100 (fast_warp.eval, 64
    # worlds per batch) 35x slower per step and still not repeatable (docs/evaluation.md), so it is off;
    # training keeps the base's physics
    eval_deterministic: bool = False
    # also evaluate K noisy copies of every clip (fast_warp.eval --repeats): Succ finer than one clip, and
    # how much it hangs on marginal clips, in results.json ("perturbed") and comparison.md; 1: off
    eval_repeats: int = 1
    eval_repeat_noise: float | None = None  # the copies' noise x the training noise (with K > 1); none: 0.1
    # training terminations while adapting; none: the base run's (its env.termination_protocol)
    train_protocol: str | None = None
    # also evaluate the target every N iterations while adapting (the success-vs-iteration curve,
    # curves_target_eval.png); 0: only after the last one. Training is the same either way.
    eval_interval: int = 0
    learning_rate: float | None = None  # initial PPO LR; none: the base run's final (adaptive) LR
    device: str | None = None  # none: CUDA when available, else CPU
    out: str = "logs/adapt"  # output folder
    resume: bool = False  # keep the runs already in OUT/results.json (same settings), run the rest
    # wall-clock budget: start no run that would end past it, judged by the longest run so far (this
    # call's, or the resumed rows'; a fresh call's first run always starts); the rest waits for --resume
    max_minutes: float | None = None
    # DIR,DIR,...: combine the results.json of one comparison split over processes or machines (same
    # settings, different runs) into --out, run folders included; trains and evaluates nothing
    merge: str | None = None
    verbose: bool = False  # also print rsl-rl's actor/critic module trees as each variant's are built


# --------------------------------------------------------------------------------- models
# TrainConfig fields that choose an implementation of the same computation (tested equal to rsl-rl's)
SAME_MATH_FIELDS = ("sync_free_update", "fused_adam", "sync_free_collection", "cuda_graph_update")


def base_configs(data: dict, preset: str) -> tuple[TrainConfig, EnvConfig]:
    """The pretraining TrainConfig/EnvConfig stored in a checkpoint (the preset's if absent)."""
    from fast_warp.env.config import EnvConfig

    cfg = data.get("config") or {}
    train = from_dict(TrainConfig, cfg["train"], strict=False) if "train" in cfg else train_preset(preset)
    # How the update and the rollout are computed, not what: this version's defaults, whatever the base used
    train = dataclasses.replace(train, **{k: getattr(TrainConfig(), k) for k in SAME_MATH_FIELDS})
    env = from_dict(EnvConfig, cfg["env"], strict=False) if "env" in cfg else EnvConfig()
    return train, env


def base_policy(env: TrackingEnv, train: TrainConfig, data: dict) -> torch.nn.Module:
    """The pretrained actor, in eval mode, from a loaded checkpoint."""
    from fast_warp.training.ppo import build_train_cfg
    from fast_warp.training.safe_classes import resolve_allowed

    actor_class, actor_cfg = resolve_allowed(build_train_cfg(train)["actor"], "base actor config")
    actor = actor_class(env.get_observations(), OBS_GROUPS, "actor", env.num_actions, **actor_cfg)
    actor.load_state_dict(data["actor_state_dict"])
    return actor.to(env.device).eval()


def known_protocol(flag: str, name: str) -> str:
    """``name`` if it is a termination protocol (fast_warp.eval.protocols), else exit naming ``flag``."""
    from fast_warp.eval.protocols import PROTOCOLS

    if name not in PROTOCOLS:
        raise SystemExit(f"{flag} {name!r}: choose one of {', '.join(PROTOCOLS)}")
    return name


def adapt_env_config(base: EnvConfig, args: AdaptRun) -> EnvConfig:
    """The base run's env settings with this command's device, seed, motion root and training terminations
    (--train_protocol, else the base run's). The motion root: --motion_root; else $FAST_WARP_MOTIONS if
    that folder exists; else the base run's stored folder if it exists here (it names the training
    machine's); else $FAST_WARP_MOTIONS as given, so that a missing source's error names it."""
    from fast_warp.motions.corpus import MOTION_ROOT_ENV

    protocol = known_protocol("--train_protocol", args.train_protocol or base.termination_protocol)
    env = os.environ.get(MOTION_ROOT_ENV)
    return dataclasses.replace(
        base,
        device=args.device or base.device,
        seed=args.seed,
        motion_root=args.motion_root or existing(env) or existing(base.motion_root) or env or None,
        termination_protocol=protocol,
    )


def existing(root: str | None) -> str | None:
    """``root`` if that folder exists here, else None."""
    return root if root and Path(root).expanduser().is_dir() else None


def variant_train_cfg(train: TrainConfig, adapt: AdaptConfig, base_path: str) -> dict:
    """rsl-rl train_cfg of one variant: AdaptPPO with its (λ_p, λ_k), and the residual actor if any."""
    from fast_warp.training.ppo import build_train_cfg

    cfg = build_train_cfg(dataclasses.replace(train, seed=adapt.seed))
    parseval_coef, kl_coef = adapt.coefs()
    cfg["algorithm"].update(
        class_name="fast_warp.training.adapt_ppo:AdaptPPO",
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
    env: TrackingEnv,
    train: TrainConfig,
    adapt: AdaptConfig,
    base_path: str,
    log_dir: Path | None,
    verbose: bool = False,
    on_iteration: Callable[[FastRunner, int], None] | None = None,
) -> FastRunner:
    """Train one (non-frozen) variant on ``env``; returns the runner (policy: runner.alg.get_policy()).
    ``on_iteration(runner, k)`` runs after the k-th iteration (1-based), outside the timed loop."""
    import torch

    from fast_warp.training.ppo import FastRunner

    torch.manual_seed(adapt.seed)  # same network init for every variant
    cfg = variant_train_cfg(train, adapt, base_path)
    run_config = {"adapt": to_dict(adapt), "train": to_dict(train), "env": to_dict(env.cfg), "train_cfg": cfg}
    runner = FastRunner(
        env, cfg, str(log_dir) if log_dir else None, str(env.device), run_config, env.obs_layouts,
        verbose=verbose,
    )  # fmt: skip
    if adapt.variant != "scratch":  # critic from the pretrained one (+ the whole actor for finetune)
        runner.load(base_path, load_cfg={"critic": True, "actor": adapt.variant == "finetune"})
    torch.manual_seed(adapt.seed)  # load() restores the checkpoint's RNG: re-seed the rollouts
    env.reset()
    if on_iteration is not None:
        on_iteration(runner, 0)  # the policy as it starts (scratch: not the base)
        first = runner.current_learning_iteration  # rsl-rl numbers this run's iterations from here
        runner.logger.on_iteration = lambda it: on_iteration(runner, it - first + 1)
    runner.learn(adapt.budget)
    # SIGTERM/SIGINT: the finished variants' rows are kept on disk
    runner.exit_if_stopped("--resume true reruns it", where=f" in variant {adapt.variant}")
    return runner


# --------------------------------------------------------------------------------- CLI
def run_key(row: dict) -> tuple:
    """What identifies a row of results.json: (variant, swept value or None, seed or None)."""
    return row["variant"], row.get("setting"), row.get("seed")


def parse_variants(spec: str) -> tuple[str, ...]:
    """``all`` (the paper's seven) or a comma list of VARIANTS and EXTRA_VARIANTS (``all`` may be one of
    its items), in the given order, each once."""
    items = [v.strip() for v in spec.split(",") if v.strip()]
    names = tuple(dict.fromkeys(n for v in items for n in (VARIANTS if v == "all" else (v,))))
    unknown = [v for v in names if v not in ALL_VARIANTS]
    if unknown or not names:
        raise SystemExit(f"--variant {spec!r}: expected all or a comma list of {', '.join(ALL_VARIANTS)}")
    return names


def parse_sweep(spec: str | None, variants: tuple[str, ...], args: AdaptRun) -> tuple[str | None, list]:
    """``FIELD=V1,V2,...`` -> (field, values); (None, [None]) without a sweep. Refuses a field that no
    requested variant uses, a flag the sweep would override, and malformed values."""
    if spec is None:
        return None, [None]
    name, sep, values = spec.partition("=")
    field = SWEEP_ALIASES.get(name.strip(), name.strip())
    if not sep or field not in SWEEP_FIELDS:
        raise SystemExit(f"--sweep {spec!r}: expected FIELD=V1,V2,... with FIELD one of "
                         f"{', '.join([*SWEEP_FIELDS, *SWEEP_ALIASES])}")  # fmt: skip
    unused = [v for v in variants if v not in SWEEP_FIELDS[field]]
    if unused:
        raise SystemExit(f"--sweep {field}: variant(s) {', '.join(unused)} do not use {field} "
                         f"(it acts on {', '.join(SWEEP_FIELDS[field])})")  # fmt: skip
    if field != "std_mode" and getattr(args, field) is not None:
        raise SystemExit(f"--sweep {field} and --{field} together: the sweep sets {field}")
    if field == "std_mode" and args.std_mode != AdaptConfig.std_mode:
        raise SystemExit("--sweep std_mode and --std_mode together: the sweep sets std_mode")
    items = [v.strip() for v in values.split(",") if v.strip()]
    try:
        parsed = [v if field == "std_mode" else float(v) for v in items]
    except ValueError as e:
        raise SystemExit(f"--sweep {spec!r}: {e}") from e
    bad = [v for v in parsed if (v not in STD_MODES if field == "std_mode" else not v >= 0.0)]
    if bad or not parsed or len(set(parsed)) < len(parsed):
        raise SystemExit(f"--sweep {spec!r}: values must be distinct, "
                         + (f"one of {STD_MODES}" if field == "std_mode" else "numbers >= 0"))  # fmt: skip
    return field, parsed


def resolved_coefs(args: AdaptRun) -> dict[str, float]:
    """λ_p and λ_k: the flags if given, else the --coefficients preset's."""
    if args.coefficients in RENAMED_PRESETS:
        new = RENAMED_PRESETS[args.coefficients]
        raise SystemExit(f"--coefficients {args.coefficients!r} is now called {new!r} (λ_k = 0.1; the "
                         "default is the paper's)")  # fmt: skip
    if args.coefficients not in COEF_PRESETS:
        raise SystemExit(f"--coefficients {args.coefficients!r}: choose one of {', '.join(COEF_PRESETS)}")
    preset = COEF_PRESETS[args.coefficients]
    return {k: preset[k] if getattr(args, k) is None else getattr(args, k) for k in preset}


# Flags that decide what a row measured (besides the resolved sizes, base file and device in run_settings).
# The seed is not one: each row carries its own, so seeds can be split over calls.
RESUME_KEYS = ("motions", "source", "preset", "eval_steps", "eval_segment_s", "eval_protocol",
               "eval_deterministic", "eval_repeats", "eval_repeat_noise", "train_protocol", "learning_rate",
               "parseval_coef", "parseval_scale", "kl_coef", "residual_hidden_dims", "std_mode",
               "residual_init")  # fmt: skip
# Keys added to RESUME_KEYS later, with the value that results files written before them were made with.
LATER_KEYS = {"eval_deterministic": False, "eval_repeats": 1, "eval_repeat_noise": None}


def repeat_noise(args: AdaptRun) -> float | None:
    """The noisy copies' noise scale: --eval_repeat_noise, else the default; None without copies."""
    from fast_warp.eval.perturbed import REPEAT_NOISE

    if args.eval_repeats == 1:
        return None
    return REPEAT_NOISE if args.eval_repeat_noise is None else args.eval_repeat_noise


def run_settings(
    args: AdaptRun, budget: int, base_path: str, device: torch.device, sweep_field: str | None = None
) -> dict:
    """Everything a row of results.json depends on, resolved: ``--resume`` reuses rows only if equal.
    A sweep's field is per row (``setting``), so it is left out and the swept field recorded instead."""
    preset = PRESET_SIZES[args.preset]
    now = {**to_dict(args), **resolved_coefs(args), "eval_repeat_noise": repeat_noise(args)}
    return {
        **{k: now[k] for k in RESUME_KEYS if k != sweep_field},
        "sweep": sweep_field,
        "budget": budget,
        "num_worlds": args.num_worlds or preset["num_worlds"],
        "eval_worlds": args.eval_worlds or preset["eval_worlds"],
        "base_sha256": hashlib.sha256(Path(base_path).read_bytes()).hexdigest(),
        "device": device.type,  # CPU and CUDA physics differ in the last digits, which decide edge clips
    }


def read_results(path: Path, flag: str) -> tuple[dict, list[dict]]:
    """(settings, rows) of a results.json written by ``write_results``, the rows' results parsed; ``flag``
    (--resume, --merge) names the option in the error for any other file."""
    from fast_warp.eval.metrics import MotionSetResult

    try:
        saved = json.loads(path.read_text())
        settings, rows = {**LATER_KEYS, **saved["settings"]}, list(saved["rows"])
        names = [r["variant"] for r in rows]
        known = names[:1] == [BASE_ROW] and set(names[1:]) <= set(ALL_VARIANTS)
        keys = [run_key(r) for r in rows]
        if not known or len(set(keys)) < len(keys) or any(r["seed"] is None for r in rows[1:]):
            raise ValueError(f"unexpected rows {keys}")
        for r in rows:
            for split in ("target", "source"):
                r[split] = MotionSetResult(**r[split])
    except (ValueError, KeyError, TypeError, AttributeError) as e:
        raise SystemExit(f"{flag}: {path} is not a results file of fast_warp.adapt ({e!r})") from e
    return settings, rows


def settings_differ(there: dict, now: dict, here: str = "now") -> list[str]:
    """The settings that differ, as 'key: THERE there, NOW now' (``here`` names the second)."""
    return [f"{k}: {there.get(k)!r} there, {now.get(k)!r} {here}" for k in {**there, **now}
            if there.get(k) != now.get(k)]  # fmt: skip


def resumed_rows(args: AdaptRun, settings: dict, path: Path) -> list[dict]:
    """Rows of an earlier run in ``path`` (results.json) with the same settings; [] if there is none."""
    if not args.resume or not path.exists():
        return []
    old, rows = read_results(path, "--resume")
    wrong = settings_differ(old, settings)
    if wrong:
        coefs_there = {k: old.get(k) for k in ("parseval_coef", "kl_coef")}
        named = [name for name, coefs in COEF_PRESETS.items() if coefs == coefs_there]
        if named and coefs_there != {k: settings.get(k) for k in coefs_there}:  # say how to match them
            wrong.append(f"its coefficients are --coefficients {named[0]}'s")
        raise SystemExit(f"--resume: {path} was made with other settings ({'; '.join(wrong)})")
    return rows


def check_method_flags(args: AdaptRun, variants: tuple[str, ...]) -> None:
    """Every method flag must act on some requested variant (else it is refused), and be consistent."""
    residual = [v for v in variants if v in RESIDUAL_VARIANTS]
    for flag, default in (("std_mode", AdaptConfig.std_mode), ("residual_init", AdaptConfig.residual_init)):
        if getattr(args, flag) != default and not residual:
            raise SystemExit(f"--{flag} acts on the residual variants ({', '.join(RESIDUAL_VARIANTS)}): "
                             f"none of them in --variant {args.variant!r}")  # fmt: skip
    try:
        for v in residual:
            AdaptConfig(variant=v, std_mode=args.std_mode, residual_init=args.residual_init).init()
    except ValueError as e:
        raise SystemExit(f"python -m fast_warp.adapt: error: {e}") from e
    if args.seeds is not None and (not args.seeds or len(set(args.seeds)) < len(args.seeds)):
        raise SystemExit(f"--seeds {args.seeds!r}: expected distinct integers")


def run(args: AdaptRun) -> list[dict]:
    import torch

    from fast_warp.env.tracking import TrackingEnv
    from fast_warp.first_run import announce_compile
    from fast_warp.motions.sets import motion_set_label
    from fast_warp.training.checkpoint import load_checkpoint

    if args.merge is not None:
        from fast_warp.adapt_merge import merge_results

        return merge_results(args)
    started = time.time()
    preset = PRESET_SIZES[args.preset]
    variants = parse_variants(args.variant)
    check_method_flags(args, variants)
    sweep_field, sweep_values = parse_sweep(args.sweep, variants, args)
    coefs = resolved_coefs(args)
    seeds = tuple(args.seeds) if args.seeds is not None else (args.seed,)
    base_path = str(args.base or BUNDLED_BASE)
    if args.budget is not None and args.budget < 1:  # before loading anything: an unadapted row is no result
        raise SystemExit(f"python -m fast_warp.adapt: error: --budget {args.budget}: must be >= 1")
    if args.eval_segment_s is not None and not args.eval_segment_s > 0:
        raise SystemExit(
            f"python -m fast_warp.adapt: error: --eval_segment_s {args.eval_segment_s}: must be > 0 seconds"
        )
    if args.eval_interval < 0:
        raise SystemExit(
            f"python -m fast_warp.adapt: error: --eval_interval {args.eval_interval}: must be >= 0"
        )
    if args.eval_repeats < 1:
        raise SystemExit(
            f"python -m fast_warp.adapt: error: --eval_repeats {args.eval_repeats}: must be >= 1"
        )
    noise = args.eval_repeat_noise
    if noise is not None and (args.eval_repeats == 1 or not (math.isfinite(noise) and noise > 0)):
        raise SystemExit(f"python -m fast_warp.adapt: error: --eval_repeat_noise {noise}: a finite scale "
                         "> 0, read only with --eval_repeats K > 1")  # fmt: skip
    if args.max_minutes is not None and not args.max_minutes > 0:
        raise SystemExit(f"python -m fast_warp.adapt: error: --max_minutes {args.max_minutes}: must be > 0")
    with user_errors("python -m fast_warp.adapt"):
        data = load_checkpoint(base_path)
    train, env_cfg = base_configs(data, args.preset)
    # Adam's first steps have size ~LR whatever the gradient: at the pretraining's initial 1e-3 they would
    # knock a zero-initialised residual far from the base before the adaptive schedule reacts.
    lr = args.learning_rate or data["optimizer_state_dict"]["param_groups"][0]["lr"]
    train = dataclasses.replace(train, learning_rate=lr)
    env_cfg = adapt_env_config(env_cfg, args)
    from fast_warp.motions.corpus import is_corpus_spec
    from fast_warp.motions.sets import find_motion_files

    if env_cfg.motion_root and any(is_corpus_spec(s) for s in (args.motions, args.source)):
        print(f"motion root {env_cfg.motion_root}")  # of three candidates (adapt_env_config): say which
    with user_errors("python -m fast_warp.adapt"):  # a missing motion source: one line, before compiling
        for spec in (args.motions, args.source):
            find_motion_files(spec, env_cfg.motion_root)
    if args.preset == "cpu":
        torch.set_num_threads(1)  # fastest for small models on a shared CPU (as fast_warp.train)
    train_cfg = dataclasses.replace(
        env_cfg, motions=args.motions, num_worlds=args.num_worlds or preset["num_worlds"]
    )
    known_protocol("--eval_protocol", args.eval_protocol)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    announce_compile(env_cfg.device)  # the first env below compiles MuJoCo-Warp's kernels on a cold cache
    # fast_warp.eval's evaluation of the target (adaptation) and source (retention) sets, with the base
    # run's env settings (CoM terms, gains) and the evaluation physics (deterministic: no seed).
    # the flag decides both ways (a base trained with sim.deterministic is evaluated without it on false)
    eval_cfg = dataclasses.replace(
        env_cfg, sim=dataclasses.replace(env_cfg.sim, deterministic=args.eval_deterministic)
    )
    evaluators = {
        split: MotionSetEvaluator(
            eval_cfg,
            eval_motions(spec, args.eval_steps, env_cfg.motion_root),
            f"{split} {motion_set_label(spec)}",
            args.eval_protocol,
            args.eval_worlds or preset["eval_worlds"],
            args.eval_segment_s,
            args.eval_repeats,
            repeat_noise(args) or 0.0,
        )
        for split, spec in (("target", args.motions), ("source", args.source))
    }

    def measure(policy: torch.nn.Module, method: str) -> dict:
        """The row's results: target and source, and with --eval_repeats their noisy copies'."""
        res = {split: evaluate(policy, method) for split, evaluate in evaluators.items()}
        if args.eval_repeats > 1:
            res["perturbed"] = {split: ev.perturbed(policy, method, res[split].succ)
                                for split, ev in evaluators.items()}  # fmt: skip
        return res

    def report(name: str, res: dict) -> None:
        from fast_warp.eval.perturbed import summary_line

        w = max(14, len(name) + 1)
        print(f"{name:{w}s}target {result_line(res['target'])}\n{'':{w}s}source {result_line(res['source'])}")
        for split, copies in (res.get("perturbed") or {}).items():
            print(f"{'':{w}s}{split} {summary_line(copies)}")

    budget = args.budget if args.budget is not None else preset["budget"]
    settings = run_settings(args, budget, base_path, evaluators["target"].env.device, sweep_field)
    rows = resumed_rows(args, settings, out / "results.json")
    done = {run_key(r) for r in rows}
    if done:
        print(f"resuming {out / 'results.json'}: keeping {len(done)} rows")
    env = TrackingEnv(train_cfg)
    if (BASE_ROW, None, None) not in done:
        before = measure(base_policy(env, train, data), BASE_ROW)
        rows = [{"variant": BASE_ROW, "seed": None, **before}, *rows]
        write_results(args, settings, rows, out / "results.json")  # after every new row: resumable
    base_row = next(r for r in rows if r["variant"] == BASE_ROW)
    before = {k: base_row[k] for k in ("target", "source", "perturbed") if k in base_row}
    report(BASE_ROW, before)
    method = {f.name: getattr(args, f.name) for f in dataclasses.fields(AdaptConfig)} | coefs
    # seed-major: a comparison stopped part-way has every variant at its first seeds
    planned = list(itertools.product(seeds, variants, sweep_values))
    # for --max_minutes: the resumed runs' times (their wall clock ran elsewhere), then this call's
    run_seconds = [r["wall_s"] for r in rows if r.get("run") and r.get("wall_s")]
    for i, (seed, variant, value) in enumerate(planned):
        key = (variant, value, seed)
        name = run_name(variant, sweep_field, value, seed)
        if key in done:
            report(name, next(r for r in rows if run_key(r) == key))
            continue
        if args.max_minutes is not None and run_seconds:
            if time.time() - started + max(run_seconds) > 60.0 * args.max_minutes:
                left = sum((v, x, s) not in done for s, v, x in planned[i:])
                print(f"--max_minutes {args.max_minutes:g}: {left} run(s) not started (the longest so far "
                      f"took {max(run_seconds):.0f} s); rerun with --resume true to finish them")  # fmt: skip
                break
        setting = {} if sweep_field is None else {sweep_field: value}
        adapt = AdaptConfig(**{**method, "variant": variant, "budget": budget, "seed": seed, **setting})
        start = time.time()
        row = {"variant": variant, "seed": seed}
        if sweep_field is not None:
            row["setting"] = value
        if variant == "frozen":  # the base's results under this run's name
            after = {k: v if k == "perturbed" else dataclasses.replace(v, method=name)
                     for k, v in before.items()}  # fmt: skip
            row.update(after, checkpoint=base_path)
        else:
            # fresh env: the adaptive sampler must not carry another run's statistics
            env = TrackingEnv(dataclasses.replace(train_cfg, seed=seed))
            shutil.rmtree(out / name, ignore_errors=True)  # an interrupted attempt's logs, checkpoints
            curve: list[dict] = []
            hook = None
            if args.eval_interval:
                starts_as_base = adapt.is_residual or variant == "finetune"  # zero last layer; base weights
                at_start = before["target"] if starts_as_base else None
                hook = periodic_eval(evaluators["target"], args.eval_interval, budget, name, curve, at_start)
            runner = adapt_variant(env, train, adapt, base_path, out / name, args.verbose, hook)
            ckpt = str(out / name / "adapted.pt")
            runner.save(ckpt)
            after = measure(runner.alg.get_policy().eval(), name)
            row.update(after, checkpoint=ckpt, run=name, **regulariser_stats(out / name))
            if args.eval_interval:  # from the starting policy (iteration 0) to the final evaluation
                row["target_curve"] = [*curve, curve_point(budget, after["target"])]
                row["probe_s"] = sum(p.pop("seconds") for p in curve)  # included in wall_s
        row["wall_s"] = time.time() - start
        run_seconds.append(row["wall_s"])
        rows.append(row)
        report(name, after)
        write_results(args, settings, rows, out / "results.json")
    write_outputs(rows, out, sweep_field, settings)
    return rows


def write_results(args: AdaptRun | dict, settings: dict, rows: list[dict], path: Path) -> None:
    """results.json (atomically): base first, then ALL_VARIANTS' order, settings, seeds; ``args`` are the
    latest call's (the rows may come from several ``--resume`` calls; a merge's: its parts and OUT),
    ``settings`` what every row was measured with."""
    from fast_warp.eval.metrics import MotionSetResult

    rows.sort(key=row_order)
    serial = [{k: v.to_dict() if isinstance(v, MotionSetResult) else v for k, v in r.items()} for r in rows]
    saved = {"args": args if isinstance(args, dict) else to_dict(args), "settings": settings, "rows": serial}
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(saved, indent=2, default=_json_default) + "\n")
    tmp.replace(path)


def _json_default(x):
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def main(argv: list[str] | None = None) -> None:
    prog = "python -m fast_warp.adapt"
    try:
        run(parse_args(AdaptRun(), argv, description=__doc__, prog=prog))
    except SystemExit as e:  # a refusal raised as SystemExit("message"): argparse's form and exit code 2
        if not isinstance(e.code, str):
            raise
        fail(prog, e.code.removeprefix(f"{prog}: error: "))


if __name__ == "__main__":
    main()
