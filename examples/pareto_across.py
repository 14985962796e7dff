"""One Pareto plot from several `fast_warp.adapt` outputs: a variant comparison and coefficient sweeps,
one point per variant or swept setting (mean ± std over seeds), target against source retention.

    python examples/pareto_across.py runs/adapt_m runs/adapt_m_sweep_kl_coef \\
        runs/adapt_m_sweep_parseval_coef --out pareto_all.png [--skip scratch]

The folders must share what makes their points comparable (base file, target, source, budget, sizes,
evaluation); the first folder's base row is drawn. FAST at the paper's preset (its λ_p and λ_k, the
base's std) is a gold star.
A label may appear in one folder only (two comparisons of the same variants are refused); the same
setting under two labels (``fast`` in a comparison at the paper's values and ``fast kl_coef=0.0001`` in
a sweep holding λ_p at the paper's) is drawn twice.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from fast_warp.adapt import read_results
from fast_warp.adapt_report import BASE_ROW, at_paper_coefs, group_label, plot_pareto

# What may differ between the folders: each point is labelled with what it swept. Every other setting
# of run_settings must match (results files from before a setting existed read as its default), and
# std_mode across the folders that do not sweep it (gather).
MAY_DIFFER = ("parseval_coef", "kl_coef", "std_mode", "sweep")


def differences(first: tuple[Path, dict], settings: dict, keys=None) -> list[str]:
    """'key: FIRST in DIR, NOW here' for the settings that differ (default: all but MAY_DIFFER)."""
    keys = keys or sorted({*first[1], *settings} - set(MAY_DIFFER))
    return [f"{k}: {first[1].get(k)!r} in {first[0]}, {settings.get(k)!r} here"
            for k in keys if settings.get(k) != first[1].get(k)]  # fmt: skip


def gather(dirs: list[Path], skip: set[str]) -> tuple[dict[str, list[dict]], set[str]]:
    """({label: rows over seeds}, labels at the paper's coefficients), the base first."""
    groups: dict[str, list[dict]] = {}
    marked: set[str] = set()
    first = std_first = None
    for d in dirs:
        settings, rows = read_results(d / "results.json", "pareto_across")
        if first is None:
            first = (d, settings)
        wrong = differences(first, settings)
        if settings.get("sweep") != "std_mode":  # std_mode: the same in every folder that does not sweep it
            std_first = std_first or (d, settings)
            wrong += differences(std_first, settings, ("std_mode",))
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
        if clash:  # two points under one label: the plot could not tell them apart
            raise SystemExit(f"pareto_across: the label(s) {', '.join(sorted(clash))} of {d} are also an "
                             "earlier folder's")  # fmt: skip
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
