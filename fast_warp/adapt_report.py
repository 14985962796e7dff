"""The adaptation comparison's outputs: rows grouped over seeds, the markdown tables, the Pareto, radar
and curve plots, and comparison.md (``write_outputs``). Pure functions of results.json's rows, shared
by ``fast_warp.adapt``, ``fast_warp.adapt_merge`` and ``examples/pareto_across.py``."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from fast_warp.training.adapt_config import ALL_VARIANTS, PAPER_COEFS, STD_MODES

if TYPE_CHECKING:
    from fast_warp.eval.metrics import MotionSetResult

BASE_ROW = "base (before)"


EVAL_METRICS = ("mpjpe", "mpkpe", "vel", "slip", "mpd")


def group_label(variant: str, field: str | None, value) -> str:
    return variant if field is None else f"{variant} {field}={value}"


def run_name(variant: str, field: str | None, value, seed: int) -> str:
    """The run's folder under --out (TensorBoard logs, adapted.pt)."""
    return f"{variant}{'' if field is None else f'_{field}={value}'}_s{seed}"


def row_order(row: dict) -> tuple:
    """Sort key of results.json's rows: the base first, then ALL_VARIANTS' order, settings, seeds."""
    if row["variant"] == BASE_ROW:
        return (-1, 0, "", -1)
    value = row.get("setting")
    num = isinstance(value, (int, float))
    order = STD_MODES.index(value) if value in STD_MODES else 0
    return (
        ALL_VARIANTS.index(row["variant"]),
        value if num else order,
        "" if num else str(value),
        row["seed"],
    )


def seed_groups(rows: list[dict], field: str | None) -> dict[str, list[dict]]:
    """Rows grouped over seeds: {label: [rows]} in row order (base first)."""
    groups: dict[str, list[dict]] = {}
    for r in rows:
        label = BASE_ROW if r["variant"] == BASE_ROW else group_label(r["variant"], field, r.get("setting"))
        groups.setdefault(label, []).append(r)
    return groups


def mean_over_seeds(label: str, rows: list[dict], split: str) -> MotionSetResult:
    """One MotionSetResult whose Succ and metric means are the means over seeds of the per-seed values,
    and whose std is the std over seeds (ddof 0), for the radar and the Pareto plot."""
    res = [r[split] for r in rows]
    metrics = res[0].mean.keys()
    return dataclasses.replace(
        res[0],
        method=label,
        succ=float(np.mean([x.succ for x in res])),
        mean={k: float(np.mean([x.mean[k] for x in res])) for k in metrics},
        std={k: float(np.std([x.mean[k] for x in res])) for k in metrics},
        frames_tracked=int(round(np.mean([x.frames_tracked for x in res]))),
        per_motion=[],
    )


def seed_table(groups: dict[str, list[dict]]) -> str:
    """Markdown table: per variant (and swept setting), mean ± std *over seeds* of the paper's metrics
    (each seed's value being its mean over motions) on target and source; n = number of seeds."""
    first = next(iter(groups.values()))[0]
    sets = [first[split].motion_set for split in ("target", "source")]
    cols = ["Succ (%)", *(f"{k}" for k in EVAL_METRICS)]
    head = "| method | n | " + " | ".join(f"{s}: {c}" for s in sets for c in cols) + " |"
    lines = [head, "|" + "---|" * (2 + 2 * len(cols))]
    for label, rows in groups.items():
        cells = []
        for split in ("target", "source"):
            succ = [r[split].succ for r in rows]
            cells.append(f"{np.mean(succ):.1f} ± {np.std(succ):.1f}")
            for k in EVAL_METRICS:
                v = [r[split].mean[k] for r in rows]
                cells.append(f"{np.mean(v):.4f} ± {np.std(v):.4f}")
        lines.append(f"| {label} | {len(rows)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def comparison_table(rows: list[dict], field: str | None = None) -> str:
    """The seed-aggregated table (mean ± std over seeds), then the paper's layout per run: target and
    source Succ (%), E_mpjpe, E_mpkpe, E_vel, Slip, E_mpd (mean ± std over motions), frames tracked."""
    from fast_warp.eval.metrics import MotionSetResult
    from fast_warp.eval.report import markdown_table

    results = [r[split] for r in rows for split in ("target", "source")]
    per_run = markdown_table([r if isinstance(r, MotionSetResult) else MotionSetResult(**r) for r in results],
                             EVAL_METRICS)  # fmt: skip
    return (
        "Mean ± std over seeds (each seed: its mean over motions)\n\n"
        + seed_table(seed_groups(rows, field))
        + "\n\nPer run (mean ± std over motions)\n\n"
        + per_run
    )


PARETO_PANELS = (("succ", "success (%)"), ("mpjpe", "E_mpjpe (rad)"))


def plot_pareto(groups: dict[str, list[dict]], path: Path, title: str, marked: set[str]) -> Path:
    """Target against source retention, one labelled point per setting (mean over seeds, ±std bars): left
    success (higher is better), right E_mpjpe (lower is better). ``marked`` labels (the paper's preset)
    are drawn as gold stars, the base as a grey cross; points that coincide share one annotation."""
    from fast_warp.eval.report import _pyplot

    plt = _pyplot()
    fig, axes = plt.subplots(1, len(PARETO_PANELS), figsize=(13, 5.5))
    colors = [f"C{i}" for i in range(10) if i != 7]  # C7 is grey: the base's
    if len(groups) > len(colors) + 1:  # more settings than colours: tab20 less its greys, dark shades
        colors = [plt.get_cmap("tab20")(i) for i in (*range(0, 20, 2), *range(1, 20, 2)) if i not in (14, 15)]
    for ax, (metric, unit) in zip(axes, PARETO_PANELS, strict=True):
        at: dict[tuple[float, float], list[str]] = {}
        for i, (label, rows) in enumerate(groups.items()):
            src, tgt = (np.array([r[s].succ if metric == "succ" else r[s].mean[metric] for r in rows])
                        for s in ("source", "target"))  # fmt: skip
            if label == BASE_ROW:
                style = {"marker": "X", "color": "0.45", "markersize": 11}
            elif label in marked:
                style = {"marker": "*", "color": "gold", "markeredgecolor": "k", "markersize": 18}
            else:
                style = {"marker": "o", "color": colors[i % len(colors)], "markersize": 8}
            ax.errorbar(src.mean(), tgt.mean(), xerr=src.std(), yerr=tgt.std(), linestyle="none", capsize=3,
                        label=f"{label}{' (paper)' if label in marked else ''}, n={len(rows)}",
                        zorder=3 if label in marked else 2, **style)  # fmt: skip
            short = label if label == BASE_ROW else label.split(" ", 1)[-1]
            at.setdefault((round(float(src.mean()), 6), round(float(tgt.mean()), 6)), []).append(short)
        for (x, y), names in at.items():
            text = (
                "\n".join(names) if len(names) <= 4 else f"{names[0]}\n... {names[-1]}\n({len(names)} equal)"
            )
            ax.annotate(text, (x, y), textcoords="offset points", xytext=(8, 6), fontsize=7, va="bottom")
        ax.set_xlabel(f"source retention: {unit}")
        ax.set_ylabel(f"target: {unit}")
        ax.set_title(("higher is better" if metric == "succ" else "lower is better"), fontsize=9)
        ax.grid(alpha=0.3)
        ax.margins(0.25)
        if metric == "succ":  # a percentage: keep the axes inside [0, 100] (+ room for the labels)
            (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
            ax.set_xlim(max(x0, -2.0), min(x1, 102.0))
            ax.set_ylim(max(y0, -2.0), min(y1, 102.0))
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=8, loc="upper left", bbox_to_anchor=(0.99, 0.93))
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return Path(path)


def plot_seed_curves(runs: dict[str, list[Path]], tag: str, path: Path, ylabel: str) -> Path | None:
    """TensorBoard ``tag`` against the iteration, per group: the mean over its seeds' runs, ±std shaded."""
    from fast_warp.eval.report import read_scalars

    curves = {label: [read_scalars(d, [tag]).get(tag) for d in dirs] for label, dirs in runs.items()}
    return plot_curves(curves, path, f"{tag} (mean ± std over seeds)", ylabel)


def seed_eval_curves(groups: dict[str, list[dict]]) -> dict[str, list[tuple[np.ndarray, np.ndarray]]]:
    """{label: [(iterations, target Succ %) per seed]} from the rows' ``target_curve`` (--eval_interval)."""
    out = {}
    for label, rows in groups.items():
        curves = [r["target_curve"] for r in rows if r.get("target_curve")]
        if curves:
            out[label] = [
                (np.array([p["iteration"] for p in c]), np.array([p["succ"] for p in c])) for c in curves
            ]
    return out


def mean_curve(curves: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(iterations, mean, std) over seeds, on the iterations every seed has (runs resumed into one
    folder may have been evaluated at other intervals, or logged for other lengths)."""
    common = sorted(set.intersection(*(set(np.asarray(x).tolist()) for x, _ in curves)))
    vals = np.stack([np.asarray(y)[np.searchsorted(np.asarray(x), common)] for x, y in curves])
    return np.array(common), vals.mean(0), vals.std(0)


def iterations_to_reach(groups: dict[str, list[dict]], reference: str = "residual") -> str | None:
    """Markdown table: per variant, the first evaluated iteration at which its seed-mean target success
    reaches ``reference``'s final seed-mean target success, also as a share of the reference's own
    iteration (the paper's "converges faster"); None without curves or without the reference group."""
    curves = seed_eval_curves(groups)
    if reference not in curves:
        return None
    means = {label: mean_curve(c) for label, c in curves.items()}
    level = float(means[reference][1][-1])

    def first_at(label: str) -> int | None:
        its, mean, _ = means[label]
        return next((int(i) for i, v in zip(its, mean, strict=True) if v >= level - 1e-9), None)

    ref_at = first_at(reference)
    lines = [
        f"Target success against iteration (mean over seeds); level: {reference}'s final {level:.1f} %",
        "",
        f"| method | n | final target Succ (%) | first iteration at ≥ {level:.1f} % | of {reference}'s |",
        "|---|---|---|---|---|",
    ]
    for label, c in curves.items():
        hit = first_at(label)
        share = f"{100 * hit / ref_at:.0f} %" if hit is not None and ref_at else ""
        reached = "not reached" if hit is None else str(hit)
        lines.append(f"| {label} | {len(c)} | {means[label][1][-1]:.1f} | {reached} | {share} |")
    return "\n".join(lines)


def plot_curves(
    curves: dict[str, list[tuple[np.ndarray, np.ndarray] | None]], path: Path, title: str, ylabel: str
) -> Path | None:
    """One line per group: the mean of its seeds' (iterations, values) curves, ±std shaded; None if
    there is nothing to draw."""
    from fast_warp.eval.report import _pyplot

    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 4.5))
    drawn = False
    for label, group in curves.items():
        seeds = [(np.asarray(c[0]), np.asarray(c[1])) for c in group if c is not None and len(c[0])]
        if not seeds:
            continue
        steps, mean, std = mean_curve(seeds)  # on the iterations every seed has
        (line,) = ax.plot(steps, mean, label=f"{label} (n={len(seeds)})")
        if len(seeds) > 1:
            ax.fill_between(steps, mean - std, mean + std, color=line.get_color(), alpha=0.15)
        drawn = True
    if not drawn:
        plt.close(fig)
        return None
    ax.set_title(title, fontsize=11)
    ax.set_xlabel("iteration")
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
    fig.tight_layout()
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return Path(path)


def regulariser_stats(run_dir: Path) -> dict:
    """Per-run means over iterations of the logged per-term gradient norms and loss terms (TensorBoard)."""
    from fast_warp.eval.report import read_scalars

    tags = ["Loss/grad_norm_ppo", "Loss/grad_norm_kl", "Loss/grad_norm_parseval", "Loss/kl_to_base",
            "Loss/parseval_loss", "Loss/surrogate", "Loss/entropy"]  # fmt: skip
    try:
        scalars = read_scalars(run_dir, tags)
    except Exception:  # noqa: BLE001 - a run without event files simply has no statistics
        return {}
    return {
        "logged_means": {t.split("/", 1)[1]: float(np.mean(v)) for t, (_, v) in scalars.items() if len(v)}
    }


def perturbed_table(groups: dict[str, list[dict]]) -> str | None:
    """--eval_repeats: per group, Succ over the noisy copies (each run's mean over copies, then mean ± std
    over seeds) and how many clips some copies track and others lose; None without copies."""
    copies = {label: [r["perturbed"] for r in g if r.get("perturbed")] for label, g in groups.items()}
    have = {label: runs for label, runs in copies.items() if runs}
    if not have:
        return None
    first = next(iter(have.values()))[0]["target"]
    lines = [f"Succ over {first['repeats']} noisy copies of every clip (observation noise x"
             f"{first['noise_scale']:g}; mean ± std over seeds of each run's mean over copies)", "",
             "| method | n | target Succ (%) | target: clips that vary | source Succ (%) "
             "| source: clips that vary |", "|---|---:|---:|---:|---:|---:|"]  # fmt: skip
    for label, runs in have.items():
        cells = []
        for split in ("target", "source"):
            succ = np.array([p[split]["succ_mean"] for p in runs])
            vary = np.mean([len(p[split]["clips_that_vary"]) for p in runs])
            cells += [f"{succ.mean():.1f} ± {succ.std():.1f}", f"{vary:.1f}"]
        lines.append(f"| {label} | {len(runs)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def radar_methods(means: dict[str, dict[str, MotionSetResult]]) -> tuple[list[str], list[str]]:
    """The methods the radar compares, and why the others are left out: ``frozen`` is the base row again,
    and a method that tracks no clip of either set has errors over only the frames before its falls,
    which would look better than any tracker's."""
    shown, left_out = [], []
    for label, m in means.items():
        if label == "frozen" and BASE_ROW in means:  # frozen is never swept: its label is its name
            left_out.append(f"{label} (the base)")
        elif label != BASE_ROW and m["target"].succ == 0 and m["source"].succ == 0:
            left_out.append(f"{label} (tracks no clip)")
        else:
            shown.append(label)
    return shown, left_out


def at_paper_coefs(settings: dict, row: dict, field: str | None) -> bool:
    """Whether ``row`` ran FAST as the paper's preset does: its (λ_p, λ_k), the frozen base's std and the
    default init and scale. A swept field takes the row's value, the others its results file's
    (``settings``). Such points are the Pareto plots' stars (in a std_mode sweep only ``base``)."""
    now = {**settings, field: row.get("setting")} if field else settings
    paper = {**PAPER_COEFS, "std_mode": "base", "residual_init": "auto", "parseval_scale": 2.0}
    return row["variant"] == "fast" and all(now.get(k) == v for k, v in paper.items())


def write_outputs(rows: list[dict], out: Path, sweep_field: str | None, settings: dict) -> None:
    """comparison.md, per_motion.csv, and (several groups) radar.png, pareto.png, curves_success.png."""
    from fast_warp.eval.report import plot_radar, write_per_motion_csv

    groups = seed_groups(rows, sweep_field)
    table = comparison_table(rows, sweep_field)
    copies = perturbed_table(groups)
    if copies:
        table += "\n\n" + copies
    (out / "comparison.md").write_text(table + "\n")
    write_per_motion_csv([r[split] for r in rows for split in ("target", "source")], out / "per_motion.csv")
    if len(groups) > 2:  # several variants/settings: the paper's adaptation-vs-retention radar and the curves
        means = {
            label: {s: mean_over_seeds(label, g, s) for s in ("target", "source")}
            for label, g in groups.items()
        }
        shown, left_out = radar_methods(means)
        title = "Adaptation (target set) vs retention (source set)"
        if left_out:
            title += f"\nleft out: {'; '.join(left_out)}"
        plot_radar({k: means[k]["target"] for k in shown}, {k: means[k]["source"] for k in shown},
                   out / "radar.png", title)  # fmt: skip
    if len(groups) > 1:
        marked = {lab for lab, g in groups.items() if at_paper_coefs(settings, g[0], sweep_field)}
        title = (f"sweep of {sweep_field}" if sweep_field else "variants") + " (mean ± std over seeds)"
        plot_pareto(groups, out / "pareto.png", title, marked)
        runs = {
            label: [out / r["run"] for r in g if r.get("run") and (out / r["run"]).is_dir()]
            for label, g in groups.items()
            if label != BASE_ROW
        }
        plot_seed_curves({k: v for k, v in runs.items() if v}, "Episode/success_rate",
                         out / "curves_success.png", "success rate (smoothed)")  # fmt: skip
    evals = seed_eval_curves({k: v for k, v in groups.items() if k != BASE_ROW})
    if evals:  # --eval_interval: the evaluated target success against the iteration
        plot_curves(evals, out / "curves_target_eval.png", "evaluated target success (mean ± std over seeds)",
                    "target Succ (%)")  # fmt: skip
        reach = iterations_to_reach(groups)
        if reach:
            table += "\n\n" + reach
            (out / "comparison.md").write_text(table + "\n")
    print(table)
