"""Table 3 / radar shape: run every adaptation variant, then evaluate each on target and source sets.

python examples/eval_fast_adaptation.py [--base CKPT] [--target bundled:lowq] [--source bundled:stable]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

from fast_warp.eval.__main__ import main as evaluate
from fast_warp.eval.report import plot_radar, write_report


def run(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--base", default=None)
    p.add_argument("--target", default="bundled:lowq")
    p.add_argument("--source", default="bundled:stable")
    p.add_argument("--protocol", default="train")
    p.add_argument("--out", default="logs/eval/fast_adaptation")
    a = p.parse_args(argv)
    out = Path(a.out)
    # the paper's Table 3 at its coefficients (also the default; named so that it stays the paper's)
    cmd = [sys.executable, "-m", "fast_warp.adapt", "--variant", "all", "--coefficients", "paper"]
    cmd += ["--motions", a.target]
    cmd += ["--source", a.source, "--out", str(out / "adapt")] + (["--base", a.base] if a.base else [])
    subprocess.run(cmd, check=True)
    rows = json.loads((out / "adapt" / "results.json").read_text())["rows"]
    results, target, source = [], {}, {}
    for row in rows:
        if "checkpoint" not in row:
            continue
        v = row["variant"]
        for name, motions, group in (("target", a.target, target), ("source", a.source, source)):
            r = evaluate(["--policy", row["checkpoint"], "--name", v, "--motions", motions,
                          "--protocol", a.protocol, "--out", str(out / v / name)])  # fmt: skip
            group[v] = r
            results.append(r)
    print(write_report(results, out))
    plot_radar(target, source, out / "radar.png")
    print(f"radar chart: {out / 'radar.png'}")


if __name__ == "__main__":
    run()
