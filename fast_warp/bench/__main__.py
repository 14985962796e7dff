"""Throughput benchmarks; each prints a table. Run on a GPU (results: BENCHMARKS.md).

    python -m fast_warp.bench physics [--num_worlds 1024,4096,8192] [--steps 200]
        [--collisions full,floor,corpus] [--iterations 10,5] [--ls_iterations 20,10] [--substeps 4,2]
        [--grid] [--pose default|random]   # the faithful scene first, then each setting changed alone
    python -m fast_warp.bench contacts [--num_worlds 1024] [--steps 500]
    python -m fast_warp.bench task [--num_worlds 4096,8192] [--steps 100]  # task kernels vs PyTorch twin
    python -m fast_warp.bench env [--num_worlds 4096,8192] [--steps 200]   # TrackingEnv.step vs raw physics
    python -m fast_warp.bench newton [--num_worlds 4096] [--steps 200]     # Newton backend vs BatchedSim
    python -m fast_warp.bench update [--num_worlds 4096] [--updates 10]    # PPO update: rsl-rl vs sync-free
    python -m fast_warp.bench update --profile [--top 25]                  # ... and where its time goes
    python -m fast_warp.bench profile [--num_worlds 4096] [--steps 20] [--top 25]  # GPU ms per kernel

``physics`` and ``contacts``: ``fast_warp.bench.physics``; ``task`` and ``env``: ``fast_warp.bench.task``;
``profile``: ``fast_warp.bench.profile`` (CUDA only); ``update``: ``fast_warp.bench.update`` (synthetic
rollout, no simulator; ``--device cpu --preset cpu`` for a smoke run).
"""

from __future__ import annotations

import argparse

from fast_warp.cli_errors import deprecated_alias

PROG = "python -m fast_warp.bench"
BENCHMARKS = ("physics", "contacts", "task", "env", "newton", "update", "profile")
DEFAULT_WORLDS = {"contacts": "1024", "update": "4096", "profile": "4096"}  # others: 1024,4096,8192


def int_list(text: str, what: str = "integers") -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        values = []
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: expected comma-separated {what} >= 1")
    return values


def world_counts(text: str) -> list[int]:
    return int_list(text, "world counts")


def mode_list(text: str) -> list[str]:
    from fast_warp.sim.scene import COLLISION_MODES

    modes = [m.strip() for m in text.split(",") if m.strip()]
    if not modes or any(m not in COLLISION_MODES for m in modes):
        raise argparse.ArgumentTypeError(f"{text!r}: expected comma-separated {', '.join(COLLISION_MODES)}")
    return modes


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(
        prog=PROG, description=__doc__.replace("``", ""), formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("what", choices=BENCHMARKS)
    ap.add_argument(
        "--num_worlds",
        type=world_counts,
        default=None,
        help="comma-separated world counts (default 1024,4096,8192; contacts: the first, 1024; "
        "update, profile: 4096)",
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
    ap.add_argument("--top", type=int, default=25, help="profile, update --profile: rows, most time first")
    ap.add_argument(
        "--profile", action="store_true", help="update: also profile one update per row (torch.profiler)"
    )
    ap.add_argument("--torch_compile_mode", default=None, help='update: e.g. "default" (rsl-rl compile)')
    g = ap.add_argument_group("physics settings (physics only; the faithful scene is always the first row)")
    g.add_argument(
        "--collisions", type=mode_list, default=["full"], help="collision modes, e.g. full,floor,corpus"
    )
    g.add_argument("--iterations", type=int_list, default=[10], help="Newton solver iterations, e.g. 10,5,3")
    g.add_argument("--ls_iterations", type=int_list, default=[20], help="line-search iterations, e.g. 20,10")
    g.add_argument("--substeps", type=int_list, default=[4], help="substeps per 0.02 s policy step, e.g. 4,2")
    g.add_argument("--grid", action="store_true", help="every combination instead of one change at a time")
    g.add_argument(
        "--pose", choices=("default", "random"), default="default",
        help="default: hold the default pose; random: fixed random PD targets (falls, limb contacts)",
    )  # fmt: skip
    args = ap.parse_args(argv)
    varied = [k for k in ("collisions", "iterations", "ls_iterations", "substeps", "grid", "pose")
              if getattr(args, k) != ap.get_default(k)]  # fmt: skip
    if varied and args.what != "physics":
        ap.error(f"--{', --'.join(varied)}: only for the physics benchmark")
    worlds = args.num_worlds or world_counts(DEFAULT_WORLDS.get(args.what, "1024,4096,8192"))
    steps = args.steps
    if steps < 1:
        ap.error(f"--steps {steps}: must be >= 1")
    if args.updates < 1 or args.warmup < 0:
        ap.error("--updates must be >= 1 and --warmup >= 0")
    if args.top < 1:
        ap.error(f"--top {args.top}: must be >= 1")
    if args.top != ap.get_default("top") and not (args.what == "profile" or args.profile):
        ap.error("--top: only for the profile benchmark and update --profile")
    if args.profile and args.what != "update":
        ap.error("--profile: only for the update benchmark (the env's kernels: `profile`)")
    if args.what in ("physics", "contacts"):
        from fast_warp.bench.physics import bench_contacts, bench_physics, physics_variants

        if args.what == "physics":
            variants = physics_variants(
                args.collisions, args.iterations, args.ls_iterations, args.substeps, args.grid
            )
            bench_physics(worlds, steps, args.device, variants, args.pose)
        else:
            bench_contacts(worlds[0], steps, args.device)  # the first count
    elif args.what in ("task", "env"):
        from fast_warp.bench.task import bench_env, bench_task

        (bench_task if args.what == "task" else bench_env)(worlds, steps, args.device)
    elif args.what == "update":
        import torch

        from fast_warp.bench.update import VARIANTS, bench_update, graph_unavailable

        variants = [v.strip() for v in args.variants.split(",")] if args.variants else None
        names = [v.name for v in VARIANTS]
        if variants is not None and (not variants or set(variants) - set(names)):
            ap.error(f"--variants {args.variants}: choose from {','.join(names)}")
        graphed = [v.name for v in VARIANTS if v.cuda_graph_update and v.name in (variants or ())]
        device = args.device or ("cuda" if torch.cuda.is_available() else "cpu")
        if graphed and (reason := graph_unavailable(device, args.torch_compile_mode)):
            ap.error(f"--variants {','.join(graphed)}: {reason}")
        bench_update(worlds, args.updates, args.device, args.preset, args.warmup, variants,
                     args.torch_compile_mode, args.top if args.profile else 0)  # fmt: skip
    elif args.what == "profile":
        from fast_warp.bench.profile import bench_profile

        bench_profile(worlds, steps, args.device, args.top)
    else:
        from fast_warp.sim.newton_sim import bench_newton

        for n in worlds:
            print(bench_newton(n, steps, args.device))


if __name__ == "__main__":
    main()
