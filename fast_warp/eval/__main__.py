"""Evaluate a tracking policy on a motion set under a named protocol; print and write the report.

    python -m fast_warp.eval --policy CKPT_OR_ONNX|twist2|unitree_mimic --motions bundled:stable|DIR|FILE
        --protocol base_comparison [--num_worlds N] [--segment-s S] [--out DIR] [--export-usd PATH]
        [--device cpu|cuda:0] [--name LABEL] [--sim scene.collisions=floor --sim scene.iterations=5 ...]
        [--repeats K [--repeat-noise 0.1]]
    python -m fast_warp.eval --policy POLICY.onnx --backend mujoco [--physics-hz 200|1000] [--privileged]
        [--obs-noise X] [--action-delay-ms MS] [--gain-scale S] [--friction MU] [--seed N]

Our policies (rsl-rl checkpoint or ONNX export) run batched in TrackingEnv (randomisation and
observation noise off) built from the env config stored in the checkpoint (physics, CoM-aware
setting, backend; defaults for an ONNX export); ``twist2`` and ``unitree_mimic`` run the released
controllers on CPU MuJoCo with their own gains and observations, and ``--backend mujoco`` runs an ONNX
export of ours there from what the robot senses (sim2sim: fast_warp.eval.sim2sim, conditions in
fast_warp.eval.conditions, docs/deploy.md). Writes results.md/json,
per_motion.csv (and the rollout npz and USD/video with --export-usd/--video) under --out.
``--repeats K`` adds K perturbed copies of every clip (perturbed.json): the spread of Succ when tiny
observation noise decides the marginal clips, as float rounding does between cards.
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import importlib.util
import json
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from fast_warp.cli_errors import deprecated_alias, fail, user_errors
from fast_warp.eval.cpu_args import CPU_BACKEND, PHYSICS_HZ, check_cpu_args, cpu_policy
from fast_warp.eval.metrics import MotionSetResult, failure_counts, summarize
from fast_warp.eval.perturbed import REPEAT_NOISE
from fast_warp.eval.policies import EXTERNAL_NAMES
from fast_warp.eval.protocols import PROTOCOLS, describe
from fast_warp.eval.report import write_report
from fast_warp.motions.corpus import is_corpus_spec
from fast_warp.motions.sets import load_motions, motion_set_label
from fast_warp.sim.backend import BACKENDS

if TYPE_CHECKING:
    from fast_warp.env.config import EnvConfig


PROG = "python -m fast_warp.eval"


def parse(argv: list[str] | None = None) -> argparse.Namespace:
    """Parse the ``fast-warp-eval`` command line (``argv`` None: ``sys.argv[1:]``)."""
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n")[0])
    p.add_argument(
        "--policy",
        required=True,
        help=f"checkpoint (.pt), ONNX export (.onnx) or a released baseline: {', '.join(EXTERNAL_NAMES)}",
    )
    p.add_argument(
        "--motions",
        default="bundled:stable",
        help="bundled:NAME, corpus:NAME, a corpus .yaml, a folder of clips or one clip file (any format; "
        "default bundled:stable)",
    )
    p.add_argument(
        "--motion-root",
        "--motion_root",
        default=None,
        help="where a corpus's relative paths start ($FAST_WARP_MOTIONS)",
    )
    p.add_argument(
        "--protocol",
        default="base_comparison",
        choices=PROTOCOLS,
        help="terminations and success rule (default base_comparison; adapt evaluates with train)",
    )
    p.add_argument("--num_worlds", type=int, default=None, help="worlds per batch (ours; default 64)")
    p.add_argument("--num-worlds", type=int, dest="num_worlds", help=argparse.SUPPRESS,
                   action=deprecated_alias("--num_worlds"))  # fmt: skip
    p.add_argument(
        "--segment-s",
        "--segment_s",
        type=float,
        default=None,
        help="cut long clips into segments of S seconds",
    )
    p.add_argument(
        "--no-com-aware",
        "--no_com_aware",
        action="store_true",
        help="check only: the CoM-aware setting is read from the policy; refused if it says otherwise",
    )
    p.add_argument("--out", default="logs/eval", help="results folder (default logs/eval)")
    p.add_argument("--name", default=None, help="method label in the table (default: the policy's name)")
    p.add_argument(
        "--export-usd",
        "--export_usd",
        default=None,
        help="write the rollout as USD here (fast_warp.export.usd)",
    )
    p.add_argument("--video", default=None, help="render world 0 of the rollout to this .gif/.mp4")
    p.add_argument("--device", default=None)
    p.add_argument(
        "--backend",
        default=None,
        choices=(*BACKENDS, CPU_BACKEND),
        help="physics backend (default: the checkpoint's); mujoco: plain CPU MuJoCo sim2sim (ONNX export)",
    )
    p.add_argument(
        "--sim",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="physics setting over the checkpoint's env config, repeatable (ours, batched env): "
        "scene.collisions=floor|corpus|full, scene.iterations=N, scene.ls_iterations=N, substeps=N with "
        "scene.timestep=0.02/N (the policy step must stay the checkpoint's)",
    )
    p.add_argument(
        "--repeats",
        type=int,
        default=1,
        help="ours, batched env: also run K perturbed copies of every clip (observation noise at "
        "--repeat-noise x the training noise, one stream per copy) and write Succ mean ± std over the "
        "copies to perturbed.json: how much the result hangs on marginal clips",
    )
    p.add_argument("--repeat-noise", "--repeat_noise", type=float, default=None,
                   help=f"noise scale of --repeats' copies (default {REPEAT_NOISE})")  # fmt: skip
    p.add_argument(
        "--hold-at-mean",
        "--hold_at_mean",
        default=None,
        metavar="TERM[,TERM]",
        help="ours, a checkpoint in the batched env: hold these actor observation terms (e.g. anchor_pos) "
        "at the actor normaliser's running mean, an input ablation (what train --init_from would carry "
        "onto a layout without them)",
    )
    g = p.add_argument_group("sim2sim conditions (CPU MuJoCo: --backend mujoco, twist2, unitree_mimic)")
    g.add_argument(
        "--physics-hz", "--physics_hz", type=int, default=None, help=f"one of {PHYSICS_HZ} (default 200)"
    )
    g.add_argument(
        "--action-delay-ms",
        "--action_delay_ms",
        type=float,
        default=None,
        help="0-20, a multiple of the physics step",
    )
    g.add_argument(
        "--gain-scale", "--gain_scale", type=float, default=None, help="kp and kd x S, S in 0.9-1.1"
    )
    g.add_argument("--friction", type=float, default=None, help="foot-floor friction, 0.4-1.2")
    g.add_argument(
        "--obs-noise", "--obs_noise", type=float, default=None, help="x the training observation noise (ours)"
    )
    g.add_argument("--seed", type=int, default=None, help="observation-noise seed (with --obs-noise)")
    g.add_argument(
        "--deploy-yaml",
        "--deploy_yaml",
        default=None,
        help="gains, default pose and action map from this deploy.yaml (python -m fast_warp.export deploy)",
    )
    g.add_argument(
        "--privileged",
        action="store_true",
        help="gap table only: read base_lin_vel/anchor_pos of a full-layout policy from the simulator",
    )
    args = p.parse_args(argv)
    check_repeats(p, args)
    check_cpu_args(p, args)
    check_hold_at_mean(p, args)
    args.sim_overrides = sim_overrides(p, args.sim)
    if args.num_worlds is not None and args.num_worlds < 1:
        p.error(f"--num_worlds {args.num_worlds}: must be >= 1")
    if args.motion_root is not None and not is_corpus_spec(args.motions):
        p.error(
            f"--motion-root is only read for a corpus (corpus:NAME or a .yaml), not --motions {args.motions}"
        )
    # checked before the (long) evaluation, not after it
    from fast_warp.export.formats import USD_SUFFIXES, VIDEO_SUFFIXES

    if args.export_usd:
        if Path(args.export_usd).suffix not in USD_SUFFIXES:
            p.error(f"--export-usd {args.export_usd}: the path must end in .usd, .usda or .usdc")
        if importlib.util.find_spec("pxr") is None:
            p.error("--export-usd needs usd-core (pip install usd-core)")
    if args.video:
        suffix = Path(args.video).suffix.lower()
        if suffix not in VIDEO_SUFFIXES:
            p.error(f"--video {args.video}: the path must end in .gif or .mp4")
        from fast_warp.export.video import ffmpeg_executable, offscreen_gl_problem

        if suffix == ".mp4" and ffmpeg_executable() is None:
            p.error("--video *.mp4 needs ffmpeg (pip install imageio-ffmpeg), or write a .gif")
        if problem := offscreen_gl_problem():  # the video is rendered after the whole evaluation
            p.error(f"--video: {problem}")
    return args


def check_repeats(p: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """``--repeats``/``--repeat-noise``: where and with which values they act."""
    if args.repeats < 1:
        p.error(f"--repeats {args.repeats}: must be >= 1")
    if args.repeat_noise is not None and args.repeats == 1:
        p.error("--repeat-noise: only read with --repeats K > 1")
    noise = REPEAT_NOISE if args.repeat_noise is None else args.repeat_noise
    if not (math.isfinite(noise) and noise > 0):
        p.error(f"--repeat-noise {noise}: must be a finite number > 0")
    args.repeat_noise = noise
    if args.repeats > 1 and (args.policy in EXTERNAL_NAMES or args.backend == CPU_BACKEND):
        p.error("--repeats: only for the batched env (ours); CPU MuJoCo runs take --obs-noise and --seed")


def check_hold_at_mean(p: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """``--hold-at-mean``: a comma list of actor terms, for one of our checkpoints in the batched env."""
    if args.hold_at_mean is None:
        return
    from fast_warp.kernels.observations import ACTOR_LAYOUT

    terms = [t.strip() for t in args.hold_at_mean.split(",") if t.strip()]
    known = [t.name for t in ACTOR_LAYOUT]
    if not terms or any(t not in known for t in terms) or len(set(terms)) != len(terms):
        p.error(f"--hold-at-mean {args.hold_at_mean}: a comma list of distinct actor terms, from {known}")
    if args.policy in EXTERNAL_NAMES or args.backend == CPU_BACKEND or Path(args.policy).suffix == ".onnx":
        p.error("--hold-at-mean: only for one of our checkpoints (.pt) in the batched env")
    if Path(args.policy).is_file():  # the checkpoint's own layout, before minutes of env build
        from fast_warp.training.checkpoint import load_checkpoint
        from fast_warp.training.layout_transfer import layout_terms

        try:
            stored = (load_checkpoint(args.policy).get("obs_layouts") or {}).get("policy")
        except Exception:  # an unreadable checkpoint: the evaluation's own loader says why, by name
            stored = None
        names = [n for n, _ in layout_terms(stored)] if stored else known
        if missing := [t for t in terms if t not in names]:
            p.error(f"--hold-at-mean: {missing} not in {args.policy}'s actor layout {names}")
    args.hold_at_mean = terms


def sim_overrides(p: argparse.ArgumentParser, items: list[str]) -> dict[str, str]:
    """``--sim FIELD=VALUE`` items as ``{"sim.FIELD": VALUE}`` (checked against SimConfig when applied)."""
    out = {}
    for item in items:
        key, eq, value = item.partition("=")
        if not (eq and key.strip() and value.strip()):
            p.error(f"--sim {item!r}: expected FIELD=VALUE, e.g. scene.collisions=floor")
        out[f"sim.{key.strip().removeprefix('sim.')}"] = value.strip()
    return out


def run_ours(args, out: Path) -> tuple[MotionSetResult, object]:
    """Evaluate a checkpoint or ONNX export of ours in the batched env; writes under ``out``."""
    motions = load_motions(args.motions, args.motion_root)
    print(f"evaluating {len(motions)} clip(s) of {args.motions}: {', '.join(m.name for m in motions[:8])}"
          + (" ..." if len(motions) > 8 else ""))  # fmt: skip
    base = env_config_of(args)
    env, res = evaluate_batched(args, base, motions, record=bool(args.export_usd or args.video))
    name = method_label(args)
    summary = summarize(
        res.per_motion, res.names, res.frames_total, name, motion_set_label(args.motions), args.protocol
    )
    summary.nonfinite_actions = res.nonfinite_actions
    if res.nonfinite_actions:
        print(f"warning: the policy produced NaN/inf actions in {res.nonfinite_actions} world-steps: it has "
              "diverged, and the numbers below measure a broken policy", file=sys.stderr)  # fmt: skip
    rollout = None
    if res.trajectories is not None:
        from fast_warp.export.rollout import Rollout

        t = res.trajectories
        rollout = Rollout(
            fps=env.motions.fps, names=[res.names[c] for c in _job_clips(env, args.segment_s)], **t
        )
    if args.repeats > 1:
        del env  # one evaluation env at a time
        gc.collect()
        perturbed = run_perturbed(args, base, motions, summary.succ)
        (out / "perturbed.json").write_text(json.dumps(perturbed, indent=2) + "\n")
    return summary, rollout


def method_label(args) -> str:
    """The table's method label: ``--name`` or the policy's file name, then its ``--sim`` overrides and
    held inputs, always (``--name`` included), so an ablation's rows never read like the plain policy's."""
    name = (args.name or Path(args.policy).stem) + "".join(
        f" · {k.removeprefix('sim.')}={v}" for k, v in args.sim_overrides.items()
    )
    return name + (f" · held {'+'.join(args.hold_at_mean)}" if args.hold_at_mean else "")


def evaluate_batched(args, base: EnvConfig, motions: list, record: bool = False,
                     noise_scale: float | None = None, progress: str = "evaluating"):  # fmt: skip
    """``args.policy`` on ``motions`` in a TrackingEnv set up for evaluation from ``base`` (one world per
    clip, or ``--num_worlds`` per batch with ``--segment-s``); ``noise_scale``: turn the actor's observation
    noise on at that scale of the training noise. Returns (env, EnvEvalResult)."""
    from fast_warp.env.tracking import TrackingEnv
    from fast_warp.eval.policies import load_policy
    from fast_warp.eval.rollout_runner import eval_env_config, evaluate_in_env
    from fast_warp.first_run import announce_compile

    n_jobs = len(motions) if args.segment_s is None else args.num_worlds
    worlds = max(1, min(args.num_worlds, n_jobs))
    cfg = eval_env_config(base, args.motions, args.protocol, worlds, args.device)
    if noise_scale is not None:
        from fast_warp.eval.perturbed import with_noise

        cfg = with_noise(cfg, noise_scale)
    announce_compile(cfg.device)
    env = TrackingEnv(cfg, motions)

    def make_policy(e):
        return _held(args, e, load_policy(args.policy, e.get_observations(), e.num_actions, e.device))

    res = evaluate_in_env(
        None, env, args.segment_s, record=record, make_policy=make_policy, progress=progress
    )
    return env, res


def _held(args, env, policy):
    """``policy``, with ``--hold-at-mean``'s terms held at their running mean when it is given."""
    if not args.hold_at_mean:
        return policy
    from fast_warp.eval.policies import hold_at_mean
    from fast_warp.kernels.observations import layout_slices

    return hold_at_mean(policy, args.hold_at_mean, layout_slices(env.observer.actor_layout))


def run_perturbed(args, base: EnvConfig, motions: list, succ: float) -> dict:
    """``--repeats``: K copies of every clip in one batched evaluation with the actor's observation noise
    at ``--repeat-noise`` x the training noise (``fast_warp.eval.perturbed``)."""
    from fast_warp.eval.perturbed import copies_of, copies_summary, summary_line

    k, scale = args.repeats, args.repeat_noise
    _, res = evaluate_batched(args, base, copies_of(motions, k), noise_scale=scale,
                              progress=f"{k} perturbed copies")  # fmt: skip
    out = copies_summary(res.per_motion, motions, k, scale, succ)
    print(f"perturbed: {summary_line(out)} (perturbed.json)")
    return out


def env_config_of(args) -> EnvConfig:
    """The checkpoint's env config (defaults for an ONNX export), with ``--backend`` if given.

    ``--no-com-aware`` only confirms what the policy says: it is refused when the checkpoint was
    trained CoM-aware, an ONNX export observes the CoM terms, or a checkpoint stores no env config
    (evaluation reads no rewards, and the observations follow the policy, so it could change nothing)."""
    from fast_warp.env.config import EnvConfig
    from fast_warp.eval.policies import stored_env_config

    with user_errors(PROG):
        stored = stored_env_config(args.policy)
    onnx = Path(args.policy).suffix == ".onnx"
    if args.no_com_aware and stored is None and not onnx:
        fail(
            PROG,
            f"--no-com-aware: {args.policy} stores no env config; the env setting comes from the checkpoint",
        )
    if stored is None:
        actor_obs, com_obs = _onnx_layout(args.policy)
        base = EnvConfig(actor_obs=actor_obs, com_aware=com_obs)
    else:
        base = stored
    if args.no_com_aware and base.com_aware:
        said = "observes the CoM terms (a CoM-aware export)" if onnx else "was trained with com_aware=True"
        fail(PROG, f"--no-com-aware: {args.policy} {said}; the env setting comes from the policy")
    cfg = dataclasses.replace(base, backend=args.backend or base.backend)
    overrides = getattr(args, "sim_overrides", {})
    if not overrides:
        return cfg
    from fast_warp.config_cli import apply_overrides

    with user_errors(PROG):  # unknown fields, bad values, derived ones (sim.num_worlds): one line
        new = apply_overrides(cfg, overrides).resolved()
    policy_dt, dt = base.sim.scene.timestep * base.sim.substeps, new.sim.scene.timestep * new.sim.substeps
    if new.backend == "newton" and new.sim.scene.collisions != "full":
        fail(PROG, f"--sim scene.collisions={new.sim.scene.collisions}: the newton backend runs only 'full'")
    # the policy acts at the rate it was trained at; only physics may change (relative tolerance: a
    # timestep typed to 6 digits, 0.00666667 for 3 substeps, is that rate)
    if abs(dt - policy_dt) > 1e-6 * policy_dt:
        fail(PROG, f"--sim: scene.timestep x substeps = {dt:g} s, the policy step is {policy_dt:g} s; "
             f"set both (e.g. substeps=2 scene.timestep={policy_dt / 2:g})")  # fmt: skip
    print("physics override: " + ", ".join(f"{k}={v}" for k, v in overrides.items()))
    return new


def _onnx_layout(path: str) -> tuple[str, bool]:
    """(ACTOR_LAYOUTS name, with CoM terms) of an ONNX export's ``observation_layout`` (full if none)."""
    if Path(path).suffix != ".onnx":
        return "full", True
    from fast_warp.export.policy import actor_layout_of
    from fast_warp.training.onnx_export import read_metadata

    with user_errors(PROG):
        layout = read_metadata(path).get("observation_layout")
    found = ("full", True) if layout is None else actor_layout_of(layout)
    if found is None:
        fail(PROG, f"{path}: its observation_layout matches no actor layout of this version")
    return found


def _job_clips(env, segment_s):
    from fast_warp.eval.rollout_runner import make_plan

    return make_plan(env.motions.host["clip_length"], env.motions.fps, segment_s).clip


def _condition_suffix(args) -> str:
    """Suffix " · MuJoCo <conditions>" for our exports and for released controllers off their defaults."""
    from fast_warp.eval.conditions import Conditions

    plain = args.policy in EXTERNAL_NAMES and args.conditions == Conditions()
    return "" if plain else f" · MuJoCo {args.conditions.label()}"


def run_external_policy(args) -> tuple[MotionSetResult, object]:
    """Evaluate a released baseline (or ``--backend cpu``) on plain CPU MuJoCo, one world at a time."""
    from fast_warp.eval.cpu_rollout import evaluate_external

    policy = cpu_policy(args, PROG)
    motions = load_motions(args.motions, args.motion_root)
    print(f"plain CPU MuJoCo: {args.conditions.label()}")
    per_motion, episodes = evaluate_external(policy, motions, args.protocol, args.conditions)
    frames_total = np.array([m.num_frames - 2 for m in motions])
    names = [m.name for m in motions]
    summary = summarize(
        per_motion,
        names,
        frames_total,
        args.name or policy.name + _condition_suffix(args),
        motion_set_label(args.motions),
        args.protocol,
    )
    rollout = None
    if args.export_usd or args.video:
        from fast_warp.export.rollout import Rollout

        t = max(e.qpos.shape[0] for e in episodes)
        pad = lambda a: np.concatenate([a, np.repeat(a[-1:], t - a.shape[0], 0)])  # noqa: E731
        fields = ("qpos", "body_pos", "body_quat", "com", "cop", "contact")
        keys = ("qpos", "body_pos_w", "body_quat_w", "com_w", "cop_w", "contact")
        arrays = {
            k: np.stack([pad(getattr(e, f)) for e in episodes]) for f, k in zip(fields, keys, strict=True)
        }
        frames = [np.minimum(np.arange(t), m.num_frames - 1) for m in motions]
        arrays["ref_body_pos_w"] = np.stack([m.body_pos_w[f] for m, f in zip(motions, frames, strict=True)])
        arrays["ref_body_quat_w"] = np.stack([m.body_quat_w[f] for m, f in zip(motions, frames, strict=True)])
        arrays["ref_qpos"] = np.concatenate(
            [arrays["ref_body_pos_w"][:, :, 0], arrays["ref_body_quat_w"][:, :, 0],
             np.stack([m.joint_pos[f] for m, f in zip(motions, frames, strict=True)])], -1
        )  # fmt: skip
        rollout = Rollout(fps=motions[0].fps, names=names, **arrays)
    return summary, rollout


def main(argv: list[str] | None = None) -> MotionSetResult:
    """Run one evaluation, write its reports under ``--out`` and return the motion-set result."""
    args = parse(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(describe(args.protocol))
    cpu = args.policy in EXTERNAL_NAMES or args.backend == CPU_BACKEND
    with user_errors(PROG):  # bad motions, checkpoints, values: one line, exit code 2
        summary, rollout = run_external_policy(args) if cpu else run_ours(args, out)
    print(write_report([summary], out, metrics=("mpjpe", "mpkpe", "vel", "slip", "mpd")))
    if counts := failure_counts(summary):
        failed = sum(not row["success"] for row in summary.per_motion)
        print(
            f"{failed} motion(s) failed; checks that ended them: "
            + ", ".join(f"{name} {n}" for name, n in counts.items())
            + " (per motion: per_motion.csv)"
        )
    if rollout is not None:
        rollout.save(out / "rollout.npz")
        print(f"rollout written to {out / 'rollout.npz'} (python -m fast_warp.export usd|video)")
    if rollout is not None and args.export_usd:
        from fast_warp.export.usd import export_usd

        export_usd(rollout, args.export_usd)
        print(f"USD written to {args.export_usd}")
    if rollout is not None and args.video:
        from fast_warp.export.video import render_video

        render_video(rollout, args.video)
        print(f"video written to {args.video}")
    print(f"report written to {out}")
    return summary


def script() -> None:
    """Console entry point: ``main`` returns the summary, which a script would turn into exit status 1."""
    main()


if __name__ == "__main__":
    main()
