"""Table 2 from pretraining arms with several seeds: every checkpoint of every arm evaluated on every
motion set, then mean ± std over each arm's seeds.

    python examples/eval_ablation.py "w.o. CoM=abl_nocom_s0.pt,abl_nocom_s1.pt" \\
        "CoM-aware=abl_com_s0.pt,abl_com_s1.pt" --motions corpus:g1moves_bj,corpus:g1moves_m \\
        --motion-root ~/motions --protocol com_ablation --out logs/eval/table2

Each (checkpoint, set) is one `python -m fast_warp.eval` run (one world per clip from frame 0, whole
clips, or `--segment-s` pieces) into OUT/<set>/<arm>/<checkpoint>/. A run whose results.json is
there already is read, not repeated, so an interrupted table resumes. The table (OUT/table.md) gives
per set and arm: the seeds, Succ, the chosen metrics (mean ± std over seeds of each seed's set mean;
ddof 0), frames tracked, and the falls per seed (clips whose failure includes the root-height check).
The arms are what `examples/gpu_pipeline.sh ablation` trains; any checkpoints fit.

`--curves RUNS` also plots each arm's training success against the iteration, mean ± std over its
seeds, into OUT/curves.png: a checkpoint ``abl_com_s0.pt`` reads the TensorBoard folders
``RUNS/*_abl_com_s0`` (the stage's run folders, one per resumed chunk, in order), and the curve is the
mean of the last ``--smooth`` iterations.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
from pathlib import Path

import numpy as np

from fast_warp.atomic import atomic_write_text
from fast_warp.eval.metrics import UNITS, MotionSetResult
from fast_warp.eval.report import LABELS, load_results
from fast_warp.motions.sets import motion_set_label

METRICS = ("mpd", "slip", "mpjpe")
FALL = "root_height"


def parse_arm(text: str) -> tuple[str, list[Path]]:
    """'LABEL=CKPT,CKPT,...' -> (label, checkpoints); the files must exist."""
    label, sep, paths = text.partition("=")
    ckpts = [Path(p.strip()) for p in paths.split(",") if p.strip()]
    if not sep or not label.strip() or not ckpts:
        raise argparse.ArgumentTypeError(f"{text!r}: expected LABEL=CHECKPOINT[,CHECKPOINT...]")
    missing = [str(p) for p in ckpts if not p.is_file()]
    if missing:
        raise argparse.ArgumentTypeError(f"arm {label.strip()!r}: no such checkpoint {', '.join(missing)}")
    return label.strip(), ckpts


def slug(label: str) -> str:
    """A folder name for an arm label ('w.o. CoM' -> 'w.o._CoM')."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", label).strip("_") or "arm"


def falls(result: MotionSetResult) -> int:
    """Clips whose failure includes the root-height check (the robot went down)."""
    return sum(FALL in row.get("failure", "").split("+") for row in result.per_motion)


def mean_std(values: list[float], fmt: str) -> str:
    v = np.asarray(values, dtype=np.float64)
    return f"{v.mean():{fmt}} ± {v.std():{fmt}}"


def arm_row(label: str, results: list[MotionSetResult], metrics: tuple[str, ...]) -> str:
    """One table row: an arm's seeds on one set."""
    cells = [label, str(len(results)), mean_std([r.succ for r in results], ".2f")]
    cells += [mean_std([r.mean[k] for r in results], ".4f") for k in metrics]
    cells.append(mean_std([r.frames_tracked for r in results], ",.0f") + f" / {results[0].frames_total:,}")
    cells.append(" / ".join(str(falls(r)) for r in results))
    return "| " + " | ".join(cells) + " |"


def table(by_set: dict[str, dict[str, list[MotionSetResult]]], metrics: tuple[str, ...]) -> str:
    """Markdown: one block per motion set, one row per arm."""
    head = ["arm", "seeds", "Succ (%)"]
    head += [LABELS[k] + (f" ({UNITS[k]})" if k in UNITS else "") for k in metrics]
    head += ["frames tracked", "falls per seed"]
    lines = []
    for set_label, arms in by_set.items():
        protocols = sorted({r.protocol for rs in arms.values() for r in rs})
        clips = next(iter(arms.values()))[0].num_motions
        lines += [f"**{set_label}** ({clips} clips, protocol {', '.join(protocols)})", ""]
        lines += ["| " + " | ".join(head) + " |", "|---|" + "---:|" * (len(head) - 1)]
        lines += [arm_row(label, rs, metrics) for label, rs in arms.items()]
        lines.append("")
    lines.append("Mean ± std over each arm's seeds (ddof 0) of the seeds' set means; errors over each "
                 "policy's own tracked frames.")  # fmt: skip
    return "\n".join(lines)


def run_curve(runs: Path, stem: str, tag: str, smooth: int) -> tuple[np.ndarray, np.ndarray]:
    """``tag`` of the run a checkpoint named ``stem`` came from: its chunk folders ``runs/*_<stem>``
    joined in order (a later chunk wins an iteration both logged), then a trailing ``smooth``-mean."""
    from fast_warp.eval.report import read_scalars

    chunks = sorted(p for p in runs.glob(f"*_{stem}") if p.is_dir())
    if not chunks:
        raise SystemExit(f"eval_ablation: no run folder {runs}/*_{stem} for the curves")
    by_step: dict[int, float] = {}
    for folder in chunks:
        steps, values = read_scalars(folder, [tag]).get(tag, ([], []))
        by_step.update(zip(np.asarray(steps).tolist(), np.asarray(values).tolist(), strict=True))
    if not by_step:
        raise SystemExit(f"eval_ablation: no scalar {tag} in {runs}/*_{stem}")
    steps = np.array(sorted(by_step))
    values = np.array([by_step[k] for k in steps])
    k = max(1, min(smooth, len(values)))
    return steps[k - 1 :], np.convolve(values, np.ones(k) / k, mode="valid")


def plot_arm_curves(arms: list[tuple[str, list[Path]]], runs: Path, out: Path, tag: str, smooth: int) -> Path:
    """Each arm's ``tag`` (mean ± std over its seeds) against the iteration, into ``out``."""
    from fast_warp.adapt_report import plot_curves

    curves = {label: [run_curve(runs, c.stem, tag, smooth) for c in ckpts] for label, ckpts in arms}
    title = f"{tag}, {smooth}-iteration mean (mean ± std over seeds)"
    return plot_curves(curves, out, title, tag.rsplit("/", 1)[-1])


def evaluate(ckpt: Path, spec: str, out: Path, args: argparse.Namespace, name: str) -> MotionSetResult:
    """``fast_warp.eval`` of one checkpoint on one set into ``out``, or its results.json if there."""
    done = out / "results.json"
    if not done.is_file():
        cmd = [sys.executable, "-m", "fast_warp.eval", "--policy", str(ckpt), "--name", name,
               "--motions", spec, "--protocol", args.protocol, "--out", str(out)]  # fmt: skip
        cmd += ["--motion-root", args.motion_root] if args.motion_root else []
        cmd += ["--segment-s", str(args.segment_s)] if args.segment_s else []
        cmd += ["--device", args.device] if args.device else []
        print(f"evaluating {ckpt} on {spec} ...", flush=True)
        if subprocess.run(cmd).returncode != 0:
            raise SystemExit(f"eval_ablation: evaluating {ckpt} on {spec} failed (its output is above)")
    (result,) = load_results(done)
    return result


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("arms", nargs="+", type=parse_arm, help="LABEL=CHECKPOINT[,CHECKPOINT...], one per arm")
    ap.add_argument("--motions", required=True, help="comma-separated motion sets, e.g. corpus:g1moves_m")
    ap.add_argument("--motion-root", default=None, help="where corpus sources live (fast_warp.eval's)")
    ap.add_argument("--protocol", default="com_ablation", help="termination protocol (Table 2's default)")
    ap.add_argument("--segment-s", type=float, default=None, help="cut clips into pieces of this length")
    ap.add_argument("--metrics", default=",".join(METRICS), help=f"columns (default {','.join(METRICS)})")
    ap.add_argument("--device", default=None, help="fast_warp.eval's --device")
    ap.add_argument("--out", type=Path, default=Path("logs/eval/ablation"))
    ap.add_argument("--curves", type=Path, default=None, help="folder of the arms' run folders: plot them")
    ap.add_argument("--curve-tag", default="Episode/success_rate", help="the scalar --curves plots")
    ap.add_argument("--smooth", type=int, default=25, help="--curves: trailing mean over N iterations")
    args = ap.parse_args(argv)
    if args.smooth < 1:
        ap.error(f"--smooth {args.smooth}: must be >= 1")
    if args.curves is not None and not args.curves.is_dir():
        ap.error(f"--curves {args.curves}: not a folder")
    metrics = tuple(m.strip() for m in args.metrics.split(",") if m.strip())
    if not metrics or set(metrics) - set(LABELS) - {"succ"} or "succ" in metrics:
        ap.error(f"--metrics {args.metrics}: choose from {', '.join(k for k in LABELS if k != 'succ')}")
    labels = [label for label, _ in args.arms]
    if len(set(labels)) != len(labels) or len({slug(x) for x in labels}) != len(labels):
        ap.error(f"arm labels must differ (also as folder names): {labels}")
    specs = [s.strip() for s in args.motions.split(",") if s.strip()]
    by_set: dict[str, dict[str, list[MotionSetResult]]] = {}
    for spec in specs:
        set_label = motion_set_label(spec)
        for label, ckpts in args.arms:
            stems = [c.stem for c in ckpts]
            if len(set(stems)) != len(stems):
                ap.error(f"arm {label!r}: two checkpoints share the name {stems}")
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
