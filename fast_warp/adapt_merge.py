"""``python -m fast_warp.adapt --merge DIR,DIR,... --out OUT``: one comparison from several partial ones.

A comparison of many variants, seeds or swept values can be split over processes sharing a GPU, or over
machines, each with its own ``--out``. Merging checks that every part was measured with the same settings
(base file, motions, sizes, coefficients: ``run_settings``) and that no run was measured differently in
two parts (the same results twice, as in OUT after an earlier merge, are kept once). It copies the run
folders (logs, ``adapted.pt``) into OUT and writes OUT's results.json, comparison.md and plots as one call
with all the runs would have. Nothing is trained or evaluated.
"""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

from fast_warp.adapt import AdaptRun, read_results, run_key, settings_differ, write_results
from fast_warp.adapt_report import BASE_ROW, write_outputs

# The flags a merge reads; any other flag would not take effect, so it is refused.
MERGE_FLAGS = ("merge", "out")


def merge_dirs(spec: str) -> list[Path]:
    dirs = [Path(d.strip()) for d in spec.split(",") if d.strip()]
    if not dirs or len({d.resolve() for d in dirs}) < len(dirs):
        raise SystemExit(f"--merge {spec!r}: expected distinct folders, comma-separated")
    missing = [str(d / "results.json") for d in dirs if not (d / "results.json").is_file()]
    if missing:
        raise SystemExit(f"--merge: no results of fast_warp.adapt at {', '.join(missing)}")
    return dirs


def check_merge_flags(args: AdaptRun) -> None:
    defaults = AdaptRun()
    ignored = [
        f"--{f.name}"
        for f in dataclasses.fields(AdaptRun)
        if f.name not in MERGE_FLAGS and getattr(args, f.name) != getattr(defaults, f.name)
    ]
    if ignored:
        raise SystemExit(f"--merge takes only --out: {', '.join(ignored)} would not take effect "
                         "(the merged parts' settings are their own)")  # fmt: skip


def moved_row(row: dict, src: Path, out: Path) -> dict:
    """``row`` with its run folder copied from ``src`` into ``out``, and its checkpoint path following it
    (also when the part was made under another path or on another machine: the path is rebuilt from the
    run's folder name)."""
    name = row.get("run")
    if not name or src.resolve() == out.resolve() or not (src / name).is_dir():
        return row
    shutil.rmtree(out / name, ignore_errors=True)  # a stale copy from an earlier merge
    shutil.copytree(src / name, out / name)
    parts = Path(row.get("checkpoint") or "").parts
    if name in parts:  # .../<run>/adapted.pt -> OUT/<run>/adapted.pt
        inside = parts[len(parts) - 1 - parts[::-1].index(name) + 1 :]
        row = {**row, "checkpoint": str(out.joinpath(name, *inside))}
    return row


def same_measurement(a: dict, b: dict) -> bool:
    """Two rows of one run with the same results: a part and an earlier merge that copied it."""
    return all(a[split] == b[split] for split in ("target", "source"))


def tracked(row: dict) -> tuple:
    """What a base row tracked: (Succ, frames) of the target and of the source."""
    return tuple((row[s].succ, row[s].frames_tracked) for s in ("target", "source"))


def describe(row: dict) -> str:
    return ", ".join(f"{succ:.2f} % in {frames} frames" for succ, frames in tracked(row))


def merge_results(args: AdaptRun) -> list[dict]:
    """Write OUT from the parts in ``args.merge``; returns the merged rows (base first)."""
    check_merge_flags(args)
    dirs, out = merge_dirs(args.merge), Path(args.out)
    if (out / "results.json").exists() and out.resolve() not in {d.resolve() for d in dirs}:
        raise SystemExit(f"--merge: {out / 'results.json'} exists and is not one of the merged parts; "
                         "name it in --merge, or choose another --out")  # fmt: skip
    parts = [(d, *read_results(d / "results.json", "--merge")) for d in dirs]
    settings = parts[0][1]
    for d, other, _ in parts[1:]:
        wrong = settings_differ(other, settings, f"in {dirs[0]}")
        if wrong:
            raise SystemExit(f"--merge: {d} was made with other settings than {dirs[0]} ({'; '.join(wrong)})")
    out.mkdir(parents=True, exist_ok=True)
    base, runs, origin = None, [], {}
    for d, _, rows in parts:
        for row in rows:
            if row["variant"] == BASE_ROW:
                if base is None:
                    base = row
                elif tracked(row) != tracked(base):  # same policy and physics; a GPU's sums can differ
                    print(f"--merge: note: {d}'s base row differs from {dirs[0]}'s (target, source: "
                          f"{describe(row)} against {describe(base)}); keeping {dirs[0]}'s")  # fmt: skip
                continue
            key = run_key(row)
            if key in origin:
                if same_measurement(runs[origin[key][1]], row):
                    continue  # OUT merged from these parts before: the same run, kept once
                raise SystemExit(f"--merge: run {row.get('run') or key} is in both {origin[key][0]} and {d}, "
                                 "with different results")  # fmt: skip
            origin[key] = (d, len(runs))
            runs.append(moved_row(row, d, out))
    rows = [base, *runs]
    write_results({"merge": args.merge, "out": args.out}, settings, rows, out / "results.json")
    print(f"merged {len(runs)} runs from {len(dirs)} parts into {out / 'results.json'}")
    write_outputs(rows, out, settings.get("sweep"), settings)
    return rows
