"""Table 2 from pretraining arms with several seeds: every checkpoint of every arm evaluated on every
motion set, then mean ± std over each arm's seeds.

    python examples/eval_ablation.py "w.o. CoM=abl_nocom_s0.pt,abl_nocom_s1.pt" \\
        "CoM-aware=abl_com_s0.pt,abl_com_s1.pt" --motions corpus:g1moves_bj,corpus:g1moves_m \\
        --motion-root ~/motions --protocol com_ablation --out logs/eval/table2

Each (checkpoint, set) is one `python -m fast_warp.eval` run (one world per clip from frame 0, whole
clips, or `--segment-s` pieces) into OUT/<set>/<arm>/<checkpoint>/. Beside its results.json goes
eval_settings.json: the checkpoint's sha256 and the evaluation's settings. A run whose two files are
there and match is read, not repeated, so an interrupted table resumes; one made from another
checkpoint (a later chunk of the same run) or with other settings is evaluated again. The table
(OUT/table.md) gives per set and arm: the seeds, Succ, the chosen metrics (mean ± std over seeds of
each seed's set mean; ddof 0; "–" for one seed), frames tracked, and the falls per seed (clips whose
failure includes the root-height check). The arms are what `examples/gpu_pipeline.sh ablation`
trains; any checkpoints fit.

`--curves RUNS` also plots each arm's training success against the iteration, mean ± std over its
seeds, into OUT/curves.png: a checkpoint ``abl_com_s0.pt`` reads the TensorBoard folders
``RUNS/<date>_<time>_abl_com_s0`` (`fast_warp.train`'s run folders, one per resumed chunk, in order),
and each point is the mean of up to ``--smooth`` iterations ending there.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np

from fast_warp.atomic import atomic_write_text
from fast_warp.eval.metrics import UNITS, MotionSetResult
from fast_warp.eval.protocols import PROTOCOLS
from fast_warp.eval.report import LABELS, load_results
from fast_warp.motions.sets import motion_set_label

METRICS = ("mpd", "slip", "mpjpe")
FALL = "root_height"
SETTINGS = "eval_settings.json"


def parse_arm(text: str) -> tuple[str, list[Path]]:
    """'LABEL=CKPT,CKPT,...' -> (label, checkpoints); the files must exist, their names differ."""
    label, sep, paths = text.partition("=")
    ckpts = [Path(p.strip()) for p in paths.split(",") if p.strip()]
    if not sep or not label.strip() or not ckpts:
        raise argparse.ArgumentTypeError(f"{text!r}: expected LABEL=CHECKPOINT[,CHECKPOINT...]")
    missing = [str(p) for p in ckpts if not p.is_file()]
    if missing:
        raise argparse.ArgumentTypeError(f"arm {label.strip()!r}: no such checkpoint {', '.join(missing)}")
    stems = [c.stem for c in ckpts]
    if len(set(stems)) != len(stems):
        raise argparse.ArgumentTypeError(f"arm {label.strip()!r}: two checkpoints share a name: {stems}")
    return label.strip(), ckpts


def slug(label: str) -> str:
    """A folder name for an arm label ('w.o. CoM' -> 'w.o._CoM')."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", label).strip("_")


def falls(result: MotionSetResult) -> int:
    """Clips whose failure includes the root-height check (the robot went down)."""
    return sum(FALL in row.get("failure", "").split("+") for row in result.per_motion)


def mean_std(values: list[float], fmt: str) -> str:
    """'mean ± std' over seeds (ddof 0); a single seed has no spread to show."""
    v = np.asarray(values, dtype=np.float64)
    return f"{v.mean():{fmt}}" + (f" ± {v.std():{fmt}}" if len(v) > 1 else " ± –")


def arm_row(label: str, results: list[MotionSetResult], metrics: tuple[str, ...]) -> str:
    """One table row: an arm's seeds on one set."""
    succ = mean_std([r.succ for r in results], ".2f")
    diverged = sum(r.nonfinite_actions for r in results)
    succ += f" (NaN actions: {diverged})" if diverged else ""  # never a plain 0 % for a diverged policy
    cells = [label, str(len(results)), succ]
    cells += [mean_std([r.mean[k] for r in results], ".4f") for k in metrics]
    cells.append(mean_std([r.frames_tracked for r in results], ",.0f") + f" / {results[0].frames_total:,}")
    cells.append(" / ".join(str(falls(r)) for r in results))
    return "| " + " | ".join(cells) + " |"


def check_comparable(set_label: str, arms: dict[str, list[MotionSetResult]]) -> None:
    """Every arm and seed of a set must have been measured on the same clips and frames."""
    shapes = {(r.num_motions, r.frames_total) for rs in arms.values() for r in rs}
    if len(shapes) > 1:
        raise SystemExit(f"eval_ablation: {set_label}'s results cover different clips or frames "
                         f"(clips, frames): {sorted(shapes)}; evaluate them alike")  # fmt: skip


def table(by_set: dict[str, dict[str, list[MotionSetResult]]], metrics: tuple[str, ...]) -> str:
    """Markdown: one block per motion set, one row per arm."""
    head = ["arm", "seeds", "Succ (%)"]
    head += [LABELS[k] + (f" ({UNITS[k]})" if k in UNITS else "") for k in metrics]
    head += ["frames tracked", "falls per seed"]
    lines = []
    for set_label, arms in by_set.items():
        check_comparable(set_label, arms)
        protocols = sorted({r.protocol for rs in arms.values() for r in rs})
        clips = next(iter(arms.values()))[0].num_motions
        lines += [f"**{set_label}** ({clips} clips, protocol {', '.join(protocols)})", ""]
        lines += ["| " + " | ".join(head) + " |", "|---|" + "---:|" * (len(head) - 1)]
        lines += [arm_row(label, rs, metrics) for label, rs in arms.items()]
        lines.append("")
    lines.append("Mean ± std over each arm's seeds (ddof 0) of the seeds' set means; errors over each "
                 "policy's own tracked frames.")  # fmt: skip
    return "\n".join(lines)


def run_folders(runs: Path, stem: str) -> list[Path]:
    """``fast_warp.train``'s folders of the run named ``stem``: <date>_<time>_<stem>[_N], in order."""
    pattern = re.compile(rf"\d{{8}}_\d{{6}}_{re.escape(stem)}(_\d+)?")
    return sorted(p for p in runs.iterdir() if p.is_dir() and pattern.fullmatch(p.name))


def run_curve(runs: Path, stem: str, tag: str, smooth: int) -> tuple[np.ndarray, np.ndarray]:
    """``tag`` of the run a checkpoint named ``stem`` came from: its chunk folders joined in order (a
    later chunk wins an iteration both logged), each point the mean of up to ``smooth`` iterations
    ending there (fewer at the start)."""
    from fast_warp.eval.report import read_scalars

    chunks = run_folders(runs, stem)
    if not chunks:
        raise SystemExit(f"eval_ablation: no run folder <date>_<time>_{stem} in {runs} for the curves")
    by_step: dict[int, float] = {}
    for folder in chunks:
        steps, values = read_scalars(folder, [tag]).get(tag, ([], []))
        by_step.update(zip(np.asarray(steps).tolist(), np.asarray(values).tolist(), strict=True))
    if not by_step:
        raise SystemExit(f"eval_ablation: no scalar {tag} in {runs}/*_{stem}")
    steps = np.array(sorted(by_step))
    values = np.array([by_step[k] for k in steps], dtype=np.float64)
    total = np.concatenate([[0.0], np.cumsum(values)])
    lo = np.maximum(np.arange(1, len(values) + 1) - smooth, 0)
    return steps, (total[1:] - total[lo]) / (np.arange(1, len(values) + 1) - lo)


def plot_arm_curves(arms: list[tuple[str, list[Path]]], runs: Path, out: Path, tag: str, smooth: int) -> Path:
    """Each arm's ``tag`` (mean ± std over its seeds) against the iteration, into ``out``."""
    from fast_warp.adapt_report import plot_curves

    curves = {label: [run_curve(runs, c.stem, tag, smooth) for c in ckpts] for label, ckpts in arms}
    title = f"{tag}, {smooth}-iteration mean (mean ± std over seeds)"
    return plot_curves(curves, out, title, tag.rsplit("/", 1)[-1])


def evaluate(ckpt: Path, spec: str, out: Path, args: argparse.Namespace, name: str) -> MotionSetResult:
    """``fast_warp.eval`` of one checkpoint on one set into ``out``, unless ``out`` holds that very
    evaluation already (same checkpoint bytes, set and settings)."""
    done, record = out / "results.json", out / SETTINGS
    sha = hashlib.sha256(ckpt.read_bytes()).hexdigest()
    settings = {"checkpoint_sha256": sha, "motions": spec, "protocol": args.protocol,
                "segment_s": args.segment_s, "motion_root": args.motion_root}  # fmt: skip
    old = json.loads(record.read_text()) if record.is_file() else None
    if not done.is_file() or old != settings:
        if done.is_file():
            why = "no record of what made it" if old is None else "made from another checkpoint or settings"
            print(f"{done}: {why}; evaluating again", flush=True)
        cmd = [sys.executable, "-m", "fast_warp.eval", "--policy", str(ckpt), "--name", name,
               "--motions", spec, "--protocol", args.protocol, "--out", str(out)]  # fmt: skip
        cmd += ["--motion-root", args.motion_root] if args.motion_root else []
        cmd += ["--segment-s", str(args.segment_s)] if args.segment_s is not None else []
        cmd += ["--device", args.device] if args.device else []
        print(f"evaluating {ckpt} on {spec} ...", flush=True)
        if subprocess.run(cmd).returncode != 0 or not done.is_file():
            raise SystemExit(f"eval_ablation: evaluating {ckpt} on {spec} failed (its output is above)")
        atomic_write_text(record, json.dumps(settings, indent=2) + "\n")
    results = load_results(done)
    if len(results) != 1 or results[0].protocol != args.protocol:
        raise SystemExit(f"eval_ablation: {done} holds {len(results)} result(s), not one under protocol "
                         f"{args.protocol}")  # fmt: skip
    return results[0]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("arms", nargs="+", type=parse_arm, help="LABEL=CHECKPOINT[,CHECKPOINT...], one per arm")
    ap.add_argument("--motions", required=True, help="comma-separated motion sets, e.g. corpus:g1moves_m")
    ap.add_argument("--motion-root", default=None, help="where corpus sources live (fast_warp.eval's)")
    ap.add_argument("--protocol", default="com_ablation", choices=PROTOCOLS, help="Table 2's by default")
    ap.add_argument("--segment-s", type=float, default=None, help="cut clips into pieces of this length")
    ap.add_argument("--metrics", default=",".join(METRICS), help=f"columns (default {','.join(METRICS)})")
    ap.add_argument("--device", default=None, help="fast_warp.eval's --device")
    ap.add_argument("--out", type=Path, default=Path("logs/eval/ablation"))
    ap.add_argument("--curves", type=Path, default=None, help="folder of the arms' run folders: plot them")
    ap.add_argument("--curve-tag", default=None, help="--curves: the scalar (default Episode/success_rate)")
    ap.add_argument("--smooth", type=int, default=None, help="--curves: mean over N iterations (default 25)")
    args = ap.parse_args(argv)
    if args.curves is None and (args.curve_tag is not None or args.smooth is not None):
        ap.error("--curve-tag and --smooth only act with --curves")
    args.curve_tag = args.curve_tag or "Episode/success_rate"
    args.smooth = 25 if args.smooth is None else args.smooth
    if args.smooth < 1:
        ap.error(f"--smooth {args.smooth}: must be >= 1")
    if args.curves is not None and not args.curves.is_dir():
        ap.error(f"--curves {args.curves}: not a folder")
    if args.segment_s is not None and not args.segment_s > 0:
        ap.error(f"--segment-s {args.segment_s}: must be > 0")
    metrics = tuple(m.strip() for m in args.metrics.split(",") if m.strip())
    if not metrics or set(metrics) - set(LABELS) - {"succ"} or "succ" in metrics:
        ap.error(f"--metrics {args.metrics}: choose from {', '.join(k for k in LABELS if k != 'succ')}")
    labels = [label for label, _ in args.arms]
    folders = [slug(x).lower() for x in labels]
    if len(set(folders)) != len(labels) or any(not f.strip(".") for f in folders):
        ap.error(f"arm labels must differ as folder names and not be only dots: {labels}")
    specs = list(dict.fromkeys(s.strip() for s in args.motions.split(",") if s.strip()))
    set_labels = [motion_set_label(s) for s in specs]
    if not specs or len(set(set_labels)) != len(specs):
        ap.error(f"--motions {args.motions}: give one or more sets with distinct names ({set_labels})")
    by_set: dict[str, dict[str, list[MotionSetResult]]] = {}
    for spec, set_label in zip(specs, set_labels, strict=True):
        for label, ckpts in args.arms:
            by_set.setdefault(set_label, {})[label] = [
                evaluate(c, spec, args.out / set_label / slug(label) / c.stem, args, f"{label} {c.stem}")
                for c in ckpts
            ]
    text = table(by_set, metrics)
    atomic_write_text(args.out / "table.md", text + "\n")
    print(text)
    print(f"\ntable written to {args.out / 'table.md'}")
    if args.curves is not None:
        path = plot_arm_curves(args.arms, args.curves, args.out / "curves.png", args.curve_tag, args.smooth)
        print(f"curves written to {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
