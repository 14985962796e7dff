"""One Pareto plot from several `fast_warp.adapt` outputs: a variant comparison and coefficient sweeps,
one point per variant or swept setting (mean ± std over seeds), target against source retention.

    python examples/pareto_across.py runs/adapt_m runs/adapt_m_sweep_kl_coef \\
        runs/adapt_m_sweep_parseval_coef --out pareto_all.png [--skip scratch]

The folders must share what makes their points comparable (base file, target, source, budget, sizes,
evaluation); the first folder's base row is drawn. Points at the paper's coefficients are gold stars.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from fast_warp.adapt import BASE_ROW, group_label, plot_pareto, read_results
from fast_warp.training.adapt_config import PAPER_COEFS

# Settings every folder must share; the coefficients, the sweep and the std mode may differ (each point
# is labelled with what it swept).
SHARED = ("base_sha256", "motions", "source", "preset", "budget", "num_worlds", "eval_worlds",
          "eval_steps", "eval_segment_s", "eval_protocol", "train_protocol", "device")  # fmt: skip


def at_paper_coefs(settings: dict, row: dict, field: str | None) -> bool:
    """Whether ``row`` ran FAST at the paper's (λ_p, λ_k): its folder's values, the swept one its own."""
    coefs = {k: settings.get(k) for k in PAPER_COEFS}
    if field in PAPER_COEFS:
        coefs[field] = row.get("setting")
    return row["variant"] == "fast" and coefs == PAPER_COEFS


def gather(dirs: list[Path], skip: set[str]) -> tuple[dict[str, list[dict]], set[str]]:
    """({label: rows over seeds}, labels at the paper's coefficients), the base first."""
    groups: dict[str, list[dict]] = {}
    marked: set[str] = set()
    first = None
    for d in dirs:
        settings, rows = read_results(d / "results.json", "pareto_across")
        if first is None:
            first = (d, settings)
        wrong = [f"{k}: {first[1].get(k)!r} in {first[0]}, {settings.get(k)!r} here"
                 for k in SHARED if settings.get(k) != first[1].get(k)]  # fmt: skip
        if wrong:
            raise SystemExit(f"pareto_across: {d} is not comparable with {first[0]} ({'; '.join(wrong)})")
        field = settings.get("sweep")
        mine: dict[str, list[dict]] = {}
        for r in rows:
            if r["variant"] == BASE_ROW:
                if BASE_ROW not in groups:
                    groups[BASE_ROW] = [r]
                continue
            if r["variant"] in skip:
                continue
            label = group_label(r["variant"], field, r.get("setting"))
            mine.setdefault(label, []).append(r)
            if at_paper_coefs(settings, r, field):
                marked.add(label)
        clash = set(mine) & set(groups)
        if clash:
            raise SystemExit(f"pareto_across: {', '.join(sorted(clash))} in {d} and in an earlier folder")
        groups.update(mine)
    return groups, marked


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("dirs", nargs="+", type=Path, help="fast_warp.adapt --out folders")
    p.add_argument("--out", type=Path, required=True, help="the PNG to write")
    p.add_argument("--skip", default="scratch", help="variants left out, comma-separated ('' for none)")
    p.add_argument("--title", default="variants and coefficient sweeps (mean ± std over seeds)")
    a = p.parse_args(argv)
    groups, marked = gather(a.dirs, {v for v in a.skip.split(",") if v})
    if len(groups) < 2:
        raise SystemExit("pareto_across: no runs to plot besides the base")
    print(f"wrote {plot_pareto(groups, a.out, a.title, marked)} ({len(groups) - 1} points)")


if __name__ == "__main__":
    main()
