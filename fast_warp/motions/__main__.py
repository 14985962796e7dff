"""``python -m fast_warp.motions {convert,inspect,synth}``: motion data tools."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from fast_warp.motions.convert import QUAT_ORDERS, SOURCES
from fast_warp.motions.format import MotionFormatError

DESCRIPTION = """Motion data tools for fast_warp (50 fps G1 motion npz files, docs/motions.md).

  convert  external clips -> annotated motion files (LAFAN1-G1 CSV, TWIST2/GMT pickle,
           mjlab npz, JSON); trims corrupt end frames, resamples to 50 fps, adds body
           poses/velocities, CoM, CoP and foot contacts
  inspect  print duration, contact phases, CoM-CoP distance, root speed and foot skating of a clip
           (a table for a set: corpus:NAME, a folder); --plot saves a figure of one clip
  synth    generate the bundled synthetic dataset (fast_warp.motions.synth; see its --help)
"""


def _convert(args: argparse.Namespace) -> int:
    """Convert every input; a bad file is reported and skipped, and the exit code says so at the end."""
    import warnings

    from fast_warp.motions.annotate import MotionWarning
    from fast_warp.motions.convert import clip_name, convert_file

    out = Path(args.out)
    targets: dict[Path, list[str]] = {}
    for path in args.inputs:
        targets.setdefault(out / f"{clip_name(Path(path))}.npz", []).append(path)
    clashes = {t: p for t, p in targets.items() if len(p) > 1}
    if clashes:
        detail = "; ".join(f"{', '.join(p)} -> {t}" for t, p in clashes.items())
        print(
            f"error: several inputs would write the same file ({detail}); convert them separately",
            file=sys.stderr,
        )
        return 2
    failed: list[str] = []
    for target, (path,) in targets.items():
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always", MotionWarning)
                motion = convert_file(
                    path, args.format, fps_origin=args.fps_origin, max_seconds=args.max_seconds,
                    source=args.source, quat_order=args.quat_order,
                )  # fmt: skip
            if args.licence is not None:
                motion.licence = args.licence
            motion.save(target)
        except (MotionFormatError, OSError) as e:
            print(f"error: {e}", file=sys.stderr)
            failed.append(path)
            continue
        for w in caught:
            print(f"warning: {w.message}", file=sys.stderr)
        steps = "; ".join(motion.preprocessing) or "none"
        print(f"{path} -> {target}: {motion.num_frames} frames, {motion.duration:.2f} s ({steps})")
    if failed:
        print(f"{len(failed)} of {len(targets)} file(s) failed: {', '.join(failed)}", file=sys.stderr)
        return 2
    return 0


def _inspect(args: argparse.Namespace) -> int:
    from fast_warp.motions.inspect import format_stats, format_table, plot_motion, summarize
    from fast_warp.motions.sets import load_motions

    motions = load_motions(args.motions, args.motion_root)
    if len(motions) != 1:
        if args.plot:
            print(f"--plot: one motion only; {args.motions} holds {len(motions)}", file=sys.stderr)
            return 2
        print(format_table([summarize(m) for m in motions]))
        return 0
    (motion,) = motions
    print(format_stats(summarize(motion), motion))
    if args.plot:
        plot_motion(motion, args.plot)
        print(f"plot written to {args.plot}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The ``python -m fast_warp.motions`` parser, one subcommand per tool (``synth`` is forwarded)."""
    parser = argparse.ArgumentParser(
        prog="python -m fast_warp.motions",
        description=DESCRIPTION,
        formatter_class=argparse.RawTextHelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", required=True)
    conv = sub.add_parser("convert", help="convert external clips to motion npz files")
    conv.add_argument("inputs", nargs="+", metavar="INPUT", help="input files (.csv[.gz], .pkl, .npz, .json)")
    conv.add_argument(
        "--format",
        default="auto",
        choices=("auto", "lafan_csv", "pkl", "npz", "json"),
        help="input format (auto: by suffix)",
    )
    conv.add_argument(
        "--source",
        default=None,
        choices=tuple(SOURCES),
        help="public source preset (format, fps, quaternion order, licence); the flags below override it: "
        + "; ".join(
            f"{k}: {v.label}, {v.fps or 'fps from file'}, {v.quat_order}" for k, v in SOURCES.items()
        ),
    )
    conv.add_argument(
        "--quat-order",
        default=None,
        choices=QUAT_ORDERS,
        help="component order of the root quaternion in CSV/pickle inputs (default xyzw); a file that is not "
        "unit or puts the pelvis on its side in this order is refused",
    )
    conv.add_argument("--out", required=True, help="output directory (one <name>.npz per input)")
    conv.add_argument(
        "--fps-origin",
        type=float,
        default=None,
        help="override the input frame rate (CSV default 30, JSON 50, pickles: their 'fps' field)",
    )
    conv.add_argument("--max-seconds", type=float, default=None, help="keep only the first S seconds")
    conv.add_argument("--licence", default=None, help="licence string to record (overrides the detected one)")
    conv.set_defaults(run=_convert)
    insp = sub.add_parser("inspect", help="print statistics of a motion file (or a table for a set)")
    insp.add_argument("motions", metavar="MOTIONS", help="a clip file, a folder, bundled:NAME or corpus:NAME")
    insp.add_argument("--motion-root", default=None, help="where a corpus's relative paths start")
    insp.add_argument("--plot", metavar="OUT.png", default=None, help="save a diagnostic figure")
    insp.set_defaults(run=_inspect)
    synth = sub.add_parser(
        "synth", help="generate synthetic motions (arguments go to fast_warp.motions.synth)"
    )
    synth.add_argument("synth_args", nargs=argparse.REMAINDER, help="arguments for the synth tool")
    synth.set_defaults(run=None)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one motion subcommand on ``argv`` (None: ``sys.argv[1:]``); returns the exit status."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["synth"]:  # hand everything after "synth" over untouched (its own --help too)
        from fast_warp.motions.synth import main as synth_main

        return synth_main(argv[1:]) or 0
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except MotionFormatError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
