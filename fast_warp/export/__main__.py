"""``python -m fast_warp.export {usd,video} ROLLOUT_OR_MOTION.npz --out PATH``,
``python -m fast_warp.export onnx CKPT.pt --out policy.onnx``,
``python -m fast_warp.export deploy POLICY.onnx --out deploy.yaml``."""

from __future__ import annotations

import argparse
import sys
import time

from fast_warp.cli_errors import user_errors
from fast_warp.export import load_rollout_or_motion


def _worlds(text: str) -> list[int]:
    return [int(w) for w in text.split(",") if w.strip()]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m fast_warp.export", description=__doc__.replace("``", ""))
    sub = ap.add_subparsers(dest="cmd", required=True)
    usd = sub.add_parser("usd", help="write an OpenUSD stage (.usd/.usdc binary, .usda text)")
    vid = sub.add_parser("video", help="render a .gif or .mp4")
    onx = sub.add_parser("onnx", help="a checkpoint's actor to ONNX, with its deployment metadata")
    onx.add_argument("input", help="rsl-rl checkpoint (.pt) of fast_warp.train")
    onx.add_argument("--out", required=True, help="the .onnx file to write")
    dep = sub.add_parser("deploy", help="an ONNX export's deploy.yaml (Unitree/mjlab deploy format)")
    dep.add_argument("input", help="ONNX export of ours (python -m fast_warp.export onnx)")
    dep.add_argument("--out", required=True, help="the .yaml file to write")
    for p in (usd, vid):
        p.add_argument("input", help="rollout npz (fast_warp.export) or motion npz (fast_warp.motions)")
        p.add_argument("--out", required=True)
        p.add_argument("--no-ghost", action="store_true", help="do not draw the reference")
    usd.add_argument("--capsules", action="store_true", help="collision primitives instead of visual meshes")
    usd.add_argument(
        "--worlds", type=_worlds, default=None, help="comma-separated world indices (default all)"
    )
    usd.add_argument("--spacing", type=float, default=1.5, help="m between worlds along +y")
    vid.add_argument("--world", type=int, default=0)
    vid.add_argument("--width", type=int, default=640)
    vid.add_argument("--height", type=int, default=480)
    vid.add_argument("--fps", type=float, default=None, help="default: the rollout's")
    vid.add_argument("--start", type=float, default=0.0, help="s")
    vid.add_argument("--duration", type=float, default=None, help="s (default: to the end)")
    args = ap.parse_args(argv)
    if args.cmd in ("onnx", "deploy"):
        return _policy_files(ap, args)

    with user_errors(ap.prog):  # a missing or malformed input: one line, exit code 2
        rollout = load_rollout_or_motion(args.input)
    t0 = time.perf_counter()
    if args.cmd == "usd":
        from fast_warp.export.usd import export_usd

        out = export_usd(
            rollout, args.out, meshes=not args.capsules, ghost=not args.no_ghost, worlds=args.worlds,
            spacing=args.spacing,
        )  # fmt: skip
    else:
        from fast_warp.export.video import render_video

        out = render_video(
            rollout, args.out, width=args.width, height=args.height, fps=args.fps, ghost=not args.no_ghost,
            world=args.world, start=args.start, duration=args.duration,
        )  # fmt: skip
    dt = time.perf_counter() - t0
    shape = f"{rollout.num_worlds} world(s) × {rollout.num_frames} frames at {rollout.fps:g} fps"
    print(f"{out}: {shape} in {dt:.2f} s")
    return 0


def _note_estimated_terms(onnx: str) -> None:
    """A deploy.yaml of a full-layout policy is valid, but the robot needs a state estimator for it."""
    import json

    from fast_warp.kernels.observations import ESTIMATED_TERMS
    from fast_warp.training.onnx_export import read_metadata

    terms = [t["name"] for t in json.loads(read_metadata(onnx)["observation_layout"])["terms"]]
    unsensed = [t for t in terms if t in ESTIMATED_TERMS]
    if unsensed:
        why = "the robot needs a state estimator for them (--env.actor_obs robot trains a policy without)"
        print(f"note: the policy observes {', '.join(unsensed)}: {why}", file=sys.stderr)


def _policy_files(ap: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    suffix = {"onnx": (".onnx",), "deploy": (".yaml", ".yml")}[args.cmd]
    if not args.out.endswith(suffix):
        ap.error(f"--out {args.out}: the path must end in {' or '.join(suffix)}")
    try:
        if args.cmd == "onnx":
            from fast_warp.export.policy import export_checkpoint_onnx

            out = export_checkpoint_onnx(args.input, args.out)
        else:
            from fast_warp.export.deploy import write_deploy_yaml

            out = write_deploy_yaml(args.input, args.out)
            _note_estimated_terms(args.input)
    except (FileNotFoundError, ValueError) as e:
        ap.exit(2, f"{ap.prog} {args.cmd}: error: {e}\n")
    print(f"{out} written")
    return 0


if __name__ == "__main__":
    sys.exit(main())
