"""Throughput benchmarks; each prints a table. Run on a GPU (results: BENCHMARKS.md).

    python -m fast_warp.bench physics [--num_worlds 1024,4096,8192] [--steps 200]
    python -m fast_warp.bench contacts [--num_worlds 1024] [--steps 500]
    python -m fast_warp.bench task [--num_worlds 4096,8192] [--steps 100]  # task kernels vs PyTorch twin
    python -m fast_warp.bench env [--num_worlds 4096,8192] [--steps 200]   # TrackingEnv.step vs raw physics
    python -m fast_warp.bench newton [--num_worlds 4096] [--steps 200]     # Newton backend vs BatchedSim
    python -m fast_warp.bench update [--num_worlds 4096] [--updates 10]    # PPO update: rsl-rl vs sync-free

``physics`` and ``contacts``: ``fast_warp.bench.physics``; ``task`` and ``env``: ``fast_warp.bench.task``;
``update``: ``fast_warp.bench.update`` (synthetic rollout, no simulator; ``--device cpu --preset cpu`` for a
smoke run).
"""

from __future__ import annotations

import argparse

from fast_warp.cli_errors import deprecated_alias

PROG = "python -m fast_warp.bench"
BENCHMARKS = ("physics", "contacts", "task", "env", "newton", "update")
DEFAULT_WORLDS = {"contacts": "1024", "update": "4096"}  # others: 1024,4096,8192


def world_counts(text: str) -> list[int]:
    try:
        worlds = [int(w) for w in text.split(",") if w.strip()]
    except ValueError:
        worlds = []
    if not worlds or min(worlds) < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: expected comma-separated world counts >= 1")
    return worlds


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(
        prog=PROG, description=__doc__.replace("``", ""), formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("what", choices=BENCHMARKS)
    ap.add_argument(
        "--num_worlds",
        type=world_counts,
        default=None,
        help="comma-separated world counts (default 1024,4096,8192; contacts: the first, 1024; update: 4096)",
    )
    ap.add_argument(
        "--worlds",
        type=world_counts,
        dest="num_worlds",
        help=argparse.SUPPRESS,
        action=deprecated_alias("--num_worlds"),
    )
    ap.add_argument("--steps", type=int, default=200, help="policy steps timed per size")
    ap.add_argument("--device", default=None, help="warp / torch device (default: cuda if available)")
    ap.add_argument("--updates", type=int, default=10, help="update: timed PPO updates per variant")
    ap.add_argument("--warmup", type=int, default=3, help="update: untimed PPO updates first")
    ap.add_argument("--preset", choices=("gpu", "cpu"), default="gpu", help="update: model / PPO sizes")
    ap.add_argument("--variants", default=None, help="update: comma-separated subset of the rows")
    ap.add_argument("--torch_compile_mode", default=None, help='update: e.g. "default" (rsl-rl compile)')
    args = ap.parse_args(argv)
    worlds = args.num_worlds or world_counts(DEFAULT_WORLDS.get(args.what, "1024,4096,8192"))
    steps = args.steps
    if steps < 1:
        ap.error(f"--steps {steps}: must be >= 1")
    if args.updates < 1 or args.warmup < 0:
        ap.error("--updates must be >= 1 and --warmup >= 0")
    if args.what in ("physics", "contacts"):
        from fast_warp.bench.physics import bench_contacts, bench_physics

        if args.what == "physics":
            bench_physics(worlds, steps, args.device)
        else:
            bench_contacts(worlds[0], steps, args.device)  # the first count
    elif args.what in ("task", "env"):
        from fast_warp.bench.task import bench_env, bench_task

        (bench_task if args.what == "task" else bench_env)(worlds, steps, args.device)
    elif args.what == "update":
        from fast_warp.bench.update import VARIANTS, bench_update

        variants = [v.strip() for v in args.variants.split(",")] if args.variants else None
        names = [v.name for v in VARIANTS]
        if variants is not None and (not variants or set(variants) - set(names)):
            ap.error(f"--variants {args.variants}: choose from {','.join(names)}")
        bench_update(worlds, args.updates, args.device, args.preset, args.warmup, variants,
                     args.torch_compile_mode)  # fmt: skip
    else:
        from fast_warp.sim.newton_sim import bench_newton

        for n in worlds:
            print(bench_newton(n, steps, args.device))


if __name__ == "__main__":
    main()
