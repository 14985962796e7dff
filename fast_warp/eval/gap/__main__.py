"""The sim2sim gap table: one ONNX export in MuJoCo-Warp (the training simulator, batched) and in plain
CPU MuJoCo at 200 Hz and 1 kHz under each sim2sim condition (fast_warp.eval.conditions), one row each.

    python -m fast_warp.eval.gap --policy policy.onnx [--privileged] [--motions bundled:stable]
        [--protocol base_comparison] [--out DIR] [--no-warp] [--quick]

Every row is ``python -m fast_warp.eval`` with the same motions and protocol (its report, one folder a
row under --out); the combined table goes to --out/results.md, row wall times to --out/timings.csv.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from fast_warp.eval.__main__ import main as eval_main
from fast_warp.eval.protocols import PROTOCOLS
from fast_warp.eval.report import write_report

METRICS = ("mpjpe", "mpkpe", "vel", "slip", "mpd")
# Per physics rate: nominal, one condition at a time at the ends of its range, then the worst together.
CONDITIONS: tuple[dict[str, str], ...] = (
    {},
    {"--obs-noise": "1"},
    {"--action-delay-ms": "10"},
    {"--action-delay-ms": "20"},
    {"--gain-scale": "0.9"},
    {"--gain-scale": "1.1"},
    {"--friction": "0.4"},
    {"--friction": "1.2"},
    {
        "--obs-noise": "1",
        "--action-delay-ms": "20",
        "--gain-scale": "0.9",
        "--friction": "0.4",
    },  # all at once
)


def rows(quick: bool) -> list[list[str]]:
    """Eval flags of every CPU MuJoCo row (``quick``: the nominal rows only)."""
    out = []
    for hz in ("200", "1000"):
        for c in CONDITIONS[:1] if quick else CONDITIONS:
            out.append(["--physics-hz", hz, *[x for kv in c.items() for x in kv]])
    return out


def main(argv: list[str] | None = None) -> str:
    """Run the sim-to-sim gap study for one ONNX policy and return the report text."""
    p = argparse.ArgumentParser(prog="python -m fast_warp.eval.gap", description=__doc__.split("\n")[0])
    p.add_argument("--policy", required=True, help="ONNX export of ours (python -m fast_warp.export onnx)")
    p.add_argument("--privileged", action="store_true", help="full-layout policy: privileged CPU terms")
    p.add_argument("--motions", default="bundled:stable")
    p.add_argument("--motion-root", default=None)
    p.add_argument("--protocol", default="base_comparison", choices=PROTOCOLS)
    p.add_argument("--out", default="logs/sim2sim_gap")
    p.add_argument("--no-warp", action="store_true", help="skip the MuJoCo-Warp row")
    p.add_argument("--quick", action="store_true", help="nominal rows only (200 Hz, 1 kHz)")
    p.add_argument("--device", default=None, help="MuJoCo-Warp row's device")
    args = p.parse_args(argv)
    if not args.policy.endswith(".onnx"):
        p.error(f"--policy {args.policy}: an ONNX export is needed (python -m fast_warp.export onnx CKPT)")
    out = Path(args.out)
    common = ["--policy", args.policy, "--motions", args.motions, "--protocol", args.protocol]
    common += ["--motion-root", args.motion_root] if args.motion_root else []
    runs: list[tuple[str, list[str]]] = []
    if not args.no_warp:
        dev = ["--device", args.device] if args.device else []
        runs.append(("MuJoCo-Warp 200 Hz (training simulator)", ["--backend", "mujoco_warp", *dev]))
    for flags in rows(args.quick):
        runs.append(("", ["--backend", "mujoco", *flags, *(["--privileged"] if args.privileged else [])]))
    results, timings = [], ["row,seconds"]
    for k, (name, flags) in enumerate(runs):
        t0 = time.perf_counter()
        res = eval_main(
            [*common, *flags, "--out", str(out / f"row{k:02d}"), *(["--name", name] if name else [])]
        )
        results.append(res)
        timings.append(f'"{res.method}",{time.perf_counter() - t0:.1f}')
    table = write_report(results, out, metrics=METRICS)
    (out / "timings.csv").write_text("\n".join(timings) + "\n")
    print(table)
    return table


def script() -> None:
    """Console entry point (``main`` returns the table, which a script would turn into exit status 1)."""
    main()


if __name__ == "__main__":
    script()
