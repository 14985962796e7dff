"""Reports: the paper's Table 1 layout (Markdown + JSON), a per-motion CSV, and plots (matplotlib, Agg).

Table: one row per method, one column group per motion set with Succ (%), then each metric as
mean ± std over motions, then frames tracked / measurable frames. Plots: training/adaptation
curves from a run's TensorBoard scalars (or a CSV ``step,tag,value``), and the radar chart of
adaptation (target set) vs retention (source set), every axis scaled so the best method is 1.
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np

from fast_warp.atomic import atomic_write_text
from fast_warp.eval.metrics import METRICS, UNITS, MotionSetResult

TABLE1_METRICS = ("mpjpe", "mpkpe", "vel")
LABELS = {
    "succ": "Succ",
    "mpjpe": "E_mpjpe",
    "mpkpe": "E_mpkpe",
    "vel": "E_vel",
    "slip": "Slip",
    "mpd": "E_mpd",
}


def _cell(r: MotionSetResult | None, k: str) -> str:
    if r is None:
        return "–"
    if k == "succ":  # a policy that emitted NaN/inf actions is flagged, never shown as a plain 0 %
        return f"{r.succ:.2f}" + (f" (NaN actions: {r.nonfinite_actions})" if r.nonfinite_actions else "")
    if k == "frames":
        return f"{r.frames_tracked}/{r.frames_total}"
    return f"{r.mean[k]:.3f} ± {r.std[k]:.3f}"


def markdown_table(results: list[MotionSetResult], metrics: tuple[str, ...] = TABLE1_METRICS) -> str:
    """Methods × motion sets × (Succ, metrics, frames), in order of first appearance."""
    methods = list(dict.fromkeys(r.method for r in results))
    sets = list(dict.fromkeys(r.motion_set for r in results))
    by = {(r.method, r.motion_set): r for r in results}
    cols = ("succ", *metrics, "frames")
    head = ["Method"] + [
        f"{s}: {LABELS.get(c, c)}" + (f" ({UNITS[c]})" if c in UNITS else "") for s in sets for c in cols
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for m in methods:
        cells = [_cell(by.get((m, s)), c) for s in sets for c in cols]
        lines.append("| " + " | ".join([m, *cells]) + " |")
    protocols = sorted({r.protocol for r in results})
    lines.append("")
    lines.append(
        f"Succ in %, metrics mean ± std over motions over tracked frames; protocol: {', '.join(protocols)}."
    )
    return "\n".join(lines)


def write_per_motion_csv(results: list[MotionSetResult], path: str | Path) -> Path:
    """Write one CSV row per (result, motion) with success, frames and every metric; returns ``path``."""
    fields = ["method", "motion_set", "protocol", "motion", "success", "frames", "frames_total"]
    fields += [*METRICS, "failure"]
    buf = io.StringIO(newline="")
    w = csv.DictWriter(buf, fieldnames=fields)
    w.writeheader()
    for r in results:
        for row in r.per_motion:
            w.writerow({"method": r.method, "motion_set": r.motion_set, "protocol": r.protocol, **row})
    return atomic_write_text(path, buf.getvalue())


def write_report(
    results: list[MotionSetResult], out: str | Path, metrics: tuple[str, ...] = TABLE1_METRICS
) -> str:
    """results.md, results.json and per_motion.csv under ``out``; returns the Markdown table."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    table = markdown_table(results, metrics)
    atomic_write_text(out / "results.md", table + "\n")
    atomic_write_text(out / "results.json", json.dumps([r.to_dict() for r in results], indent=2) + "\n")
    write_per_motion_csv(results, out / "per_motion.csv")
    return table


def load_results(path: str | Path) -> list[MotionSetResult]:
    """Read the results a ``results.json`` holds back into ``MotionSetResult``s."""
    return [MotionSetResult(**d) for d in json.loads(Path(path).read_text())]


# ------------------------------------------------------------------------------------ plots
def read_scalars(
    source: str | Path, tags: list[str] | None = None
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """{tag: (steps, values)} from a TensorBoard run folder/event file or a CSV ``step,tag,value``."""
    source = Path(source)
    out: dict[str, tuple[list, list]] = {}
    if source.suffix == ".csv":
        with source.open() as f:
            for row in csv.DictReader(f):
                s, v = out.setdefault(row["tag"], ([], []))
                s.append(float(row["step"])), v.append(float(row["value"]))
    else:
        from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

        acc = EventAccumulator(str(source), size_guidance={"scalars": 0})
        acc.Reload()
        for tag in acc.Tags()["scalars"]:
            events = acc.Scalars(tag)
            out[tag] = ([e.step for e in events], [e.value for e in events])
    if tags is not None:
        out = {t: out[t] for t in tags if t in out}
    return {t: (np.asarray(s), np.asarray(v)) for t, (s, v) in out.items()}


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_curves(
    runs: dict[str, str | Path],
    tag: str | list[str],
    path: str | Path,
    ylabel: str | list[str] | None = None,
    title: str | None = None,
) -> Path:
    """Scalars (e.g. ``Episode/success_rate``) of several runs against the iteration: one panel per tag."""
    tags = [tag] if isinstance(tag, str) else list(tag)
    data = {label: read_scalars(src, tags) for label, src in runs.items()}
    return plot_scalars(data, tags, path, ylabel, title)


def plot_scalars(
    data: dict[str, dict],
    tags: list[str],
    path: str | Path,
    ylabel: str | list[str] | None = None,
    title: str | None = None,
) -> Path:
    """``plot_curves`` on scalars already read (``{label: read_scalars(...)}``)."""
    plt = _pyplot()
    fig = scalars_figure(data, tags, ylabel, title)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)


def scalars_figure(
    data: dict[str, dict], tags: list[str], ylabel: str | list[str] | None = None, title: str | None = None
):
    """The Figure of ``plot_scalars`` (the caller closes it): a panel per tag, titled with the tag, its y
    label the tag's last part unless given; ``title`` goes above all panels."""
    labels = [ylabel] if isinstance(ylabel, str) else list(ylabel or [t.rsplit("/", 1)[-1] for t in tags])
    if len(labels) != len(tags):
        raise ValueError(f"{len(tags)} tags but {len(labels)} axis labels")
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(tags), figsize=(6 * len(tags), 4), squeeze=False)
    for ax, t, yl in zip(axes[0], tags, labels, strict=True):
        for label, scalars in data.items():
            if t in scalars:
                ax.plot(*scalars[t], label=label)
        ax.set_title(t, fontsize=11)
        ax.set_xlabel("iteration")
        ax.set_ylabel(yl)
        ax.grid(alpha=0.3)
        ax.legend()
    if title:
        fig.suptitle(title, fontsize=12)
    fig.tight_layout()
    return fig


def radar_scores(
    target: dict[str, MotionSetResult],
    source: dict[str, MotionSetResult],
    metrics: tuple[str, ...] = TABLE1_METRICS,
) -> tuple[list[str], dict[str, np.ndarray]]:
    """Axis labels and per-method scores in (0, 1]: Succ / best Succ, best error / error."""
    axes, scores = [], {m: [] for m in target}
    for name, group in (("target", target), ("source", source)):
        for k in ("succ", *metrics):
            axes.append(f"{name} {LABELS[k]}")
            vals = {m: (group[m].succ if k == "succ" else group[m].mean[k]) for m in target}
            best = max(vals.values()) if k == "succ" else min(vals.values())
            for m, v in vals.items():
                s = (v / best if best > 0 else 1.0) if k == "succ" else (best / v if v > 0 else 1.0)
                scores[m].append(float(np.nan_to_num(s)))
    return axes, {m: np.asarray(s) for m, s in scores.items()}


def plot_radar(
    target: dict[str, MotionSetResult],
    source: dict[str, MotionSetResult],
    path: str | Path,
    title: str = "Adaptation (target set) vs retention (source set)",
) -> Path:
    """The paper's adaptation-vs-retention radar chart (one polygon per method)."""
    plt = _pyplot()
    fig = radar_figure(target, source, title)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return Path(path)


def radar_figure(
    target: dict[str, MotionSetResult],
    source: dict[str, MotionSetResult],
    title: str = "Adaptation (target set) vs retention (source set)",
):
    """The matplotlib Figure of ``plot_radar`` (the caller closes it)."""
    plt = _pyplot()
    axes, scores = radar_scores(target, source)
    # Spokes half a step off 12 o'clock, clockwise: the target axes fill the right half, the source axes
    # the left, and no label sits at 3 or 9 o'clock where it ran into the polygons or off the figure.
    angles = (np.arange(len(axes)) + 0.5) * 2 * np.pi / len(axes)
    fig = plt.figure(figsize=(6.5, 6.5))
    ax = fig.add_subplot(projection="polar")
    ax.set_theta_offset(np.pi / 2)
    ax.set_theta_direction(-1)
    for m, s in scores.items():
        ax.plot(np.append(angles, angles[0]), np.append(s, s[0]), label=m, linewidth=1.8)
        ax.fill(np.append(angles, angles[0]), np.append(s, s[0]), alpha=0.1)
    ax.set_xticks(angles, axes, fontsize=9)
    ax.tick_params(axis="x", pad=10)
    for label, a in zip(ax.get_xticklabels(), angles, strict=True):
        label.set_horizontalalignment("left" if np.sin(a) > 0 else "right")  # grow away from the circle
    ax.set_ylim(0, 1.0)
    ax.set_yticks([0.25, 0.5, 0.75, 1.0], ["0.25", "0.5", "0.75", "1 = best"], fontsize=7, color="0.35")
    ax.set_rlabel_position(0)  # 12 o'clock, between the two halves' first spokes
    ax.set_title(title, fontsize=11, pad=28)
    legend = ax.legend(
        loc="upper center", bbox_to_anchor=(0.5, -0.08), ncol=min(len(scores), 4), fontsize=9, frameon=False,
        title="outer is better: each axis relative to the best method (Succ / best, best error / error)",
        title_fontsize=8,
    )  # fmt: skip
    legend.get_title().set_color("0.3")
    return fig
