"""``python -m fast_warp.teleop serve | track | bench`` (see docs/teleop.md)."""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

from fast_warp.atomic import atomic_write_text
from fast_warp.teleop.publisher import DEFAULT_ENDPOINT, FaultConfig, Publisher, PublisherConfig
from fast_warp.teleop.states import StateConfig


def _serve(a: argparse.Namespace) -> int:
    from fast_warp.teleop.source import MotionSource

    faults = FaultConfig(a.drop, a.duplicate, a.reorder, a.garbage, a.jitter_ms / 1000.0, a.seed)
    cfg = PublisherConfig(a.endpoint, a.rate, a.frames, a.duration, a.wait_subscriber, faults)
    source = MotionSource.from_spec(a.motion, loop=a.loop, keypoints=not a.no_keypoints)
    with Publisher(source, cfg) as pub:
        try:
            stats = pub.run()
        except KeyboardInterrupt:
            stats = pub.stats
    if not a.quiet:
        print(json.dumps(stats.summary()))
    return 0


def _track(a: argparse.Namespace) -> int:
    from fast_warp.teleop.policy import OnnxPolicy, export_fresh_policy
    from fast_warp.teleop.tracker import Tracker, TrackerConfig

    states = StateConfig(a.stale_timeout, a.safe_blend, a.recover_blend)
    cfg = TrackerConfig(endpoint=a.endpoint, rate=a.rate, duration_s=a.duration, queue=a.queue,
                        states=states, status_interval_s=0.0 if a.quiet else a.status_interval)  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        path = a.policy
        if path is None:
            print("no --policy: tracking with a freshly initialised (untrained) actor", file=sys.stderr)
            path = export_fresh_policy(Path(tmp) / "fresh.onnx", small=False)[1]
        with Tracker(OnnxPolicy(path), cfg) as tracker:
            try:
                stats = tracker.run()
            except KeyboardInterrupt:
                stats = tracker.stats
    summary = json.dumps(stats.summary())
    if a.json:
        atomic_write_text(a.json, summary)
    if not a.quiet:
        print(summary)
    return 0


def _bench(a: argparse.Namespace) -> int:
    from fast_warp.teleop.bench import BenchConfig, markdown, run_bench

    result = run_bench(BenchConfig(a.frames, a.rate, a.endpoint, a.policy, a.motion))
    if a.json:
        atomic_write_text(a.json, json.dumps(result))
    print(markdown(result))
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m fast_warp.teleop", description=__doc__.replace("``", ""))
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser(
        "serve",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        help="publish a motion's frames over ZeroMQ (XPUB, bind)",
    )
    s.add_argument("--motion", default="walk_in_place", help="motion .npz or bundled stable clip name")
    s.add_argument("--endpoint", default=DEFAULT_ENDPOINT, help="ZeroMQ address to bind")
    s.add_argument("--rate", type=float, default=50.0, help="Hz")
    s.add_argument("--loop", action="store_true", help="restart the clip at its end")
    s.add_argument("--frames", type=int, default=None, help="stop after N frames")
    s.add_argument("--duration", type=float, default=None, help="stop after S seconds")
    s.add_argument("--wait-subscriber", type=float, default=0.0, help="hold the first frame up to S s")
    s.add_argument("--no-keypoints", action="store_true", help="omit the end-effector key points")
    s.add_argument("--drop", type=float, default=0.0, help="fault: probability a frame is not sent")
    s.add_argument("--duplicate", type=float, default=0.0, help="fault: probability a frame is sent twice")
    s.add_argument("--reorder", type=float, default=0.0, help="fault: probability a frame is sent late")
    s.add_argument("--garbage", type=float, default=0.0, help="fault: probability of a malformed message")
    s.add_argument("--jitter-ms", type=float, default=0.0, help="fault: send delay U[0, J] ms")
    s.add_argument("--seed", type=int, default=0, help="seed of the fault injection")
    s.add_argument("--quiet", action="store_true", help="no per-second status lines")
    s.set_defaults(fn=_serve)

    t = sub.add_parser(
        "track",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        help="track the stream with an ONNX policy on the simulated G1",
    )
    t.add_argument("--policy", default=None, help="exported actor .onnx (default: untrained, plumbing only)")
    t.add_argument("--endpoint", default=DEFAULT_ENDPOINT, help="ZeroMQ address to connect to")
    t.add_argument("--rate", type=float, default=50.0, help="control loop Hz (one policy step per tick)")
    t.add_argument("--duration", type=float, default=None, help="stop after S seconds")
    t.add_argument("--queue", type=int, default=64, help="SUB receive queue (messages)")
    t.add_argument("--stale-timeout", type=float, default=StateConfig.stale_timeout_s,
                   help="s of publisher silence before STALE (blend to the safe stand)")  # fmt: skip
    t.add_argument("--safe-blend", type=float, default=StateConfig.safe_blend_s,
                   help="s to blend into the safe standing pose")  # fmt: skip
    t.add_argument("--recover-blend", type=float, default=StateConfig.recover_blend_s,
                   help="s to blend back to tracking when frames return")  # fmt: skip
    t.add_argument("--status-interval", type=float, default=1.0, help="s between status lines")
    t.add_argument("--json", default=None, help="write the final stats here")
    t.add_argument("--quiet", action="store_true", help="no status lines")
    t.set_defaults(fn=_track)

    b = sub.add_parser(
        "bench",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        help="publish → action latency and ONNX inference time (Markdown)",
    )
    b.add_argument("--frames", type=int, default=3000, help="frames to publish")
    b.add_argument("--rate", type=float, default=50.0, help="publish Hz")
    b.add_argument("--endpoint", default="tcp://127.0.0.1:5557", help="ZeroMQ address (local loop)")
    b.add_argument("--policy", default=None, help="exported actor .onnx (default: fresh, paper-sized)")
    b.add_argument("--motion", default="walk_in_place", help="motion .npz or bundled stable clip name")
    b.add_argument("--json", default=None, help="also write the results here as JSON")
    b.set_defaults(fn=_bench)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.fn(args)


if __name__ == "__main__":
    sys.exit(main())
