r"""Training curves of several runs side by side, from their TensorBoard folders or event files.

    python -m fast_warp.eval.curves with=RUN_A without=RUN_B --out curves.png \
        [--tags Episode/success_rate,Train/mean_reward,Train/mean_episode_length] [--title TEXT]

Each run is ``LABEL=PATH`` (a run folder of ``fast_warp.train``/``fast_warp.adapt``, one event file,
or a CSV ``step,tag,value``); one panel per tag, titled with it; ``--title`` goes above them all.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from fast_warp.eval.report import plot_scalars, read_scalars

DEFAULT_TAGS = "Episode/success_rate,Train/mean_reward,Train/mean_episode_length"


def main(argv: list[str] | None = None) -> Path:
    """Plot the runs' scalar tags into one PNG (``--out``) and return its path."""
    ap = argparse.ArgumentParser(prog="python -m fast_warp.eval.curves", description=__doc__.split("\n")[0])
    ap.add_argument("runs", nargs="+", help="LABEL=PATH of each run")
    ap.add_argument("--tags", default=DEFAULT_TAGS, help="comma-separated scalar tags, a panel each")
    ap.add_argument("--out", required=True, help="PNG to write")
    ap.add_argument("--title", default=None, help="figure title above the panels (default: none)")
    args = ap.parse_args(argv)
    runs = {}
    for spec in args.runs:
        label, sep, path = spec.partition("=")
        if not sep or not label or not Path(path).exists():
            raise SystemExit(f"{spec!r}: expected LABEL=PATH of an existing run folder or event file")
        runs[label] = path
    tags = [t for t in args.tags.split(",") if t]
    data = {label: read_scalars(path, tags) for label, path in runs.items()}
    for label, scalars in data.items():
        missing = [t for t in tags if t not in scalars]
        if missing:
            raise SystemExit(f"{label}: no scalar {', '.join(missing)} in {runs[label]}")
    out = plot_scalars(data, tags, args.out, title=args.title)
    print(f"wrote {out}")
    return out


def script() -> None:
    """Console entry point: ``main`` returns the figure path, which a script would make exit status 1."""
    main()


if __name__ == "__main__":
    main()
