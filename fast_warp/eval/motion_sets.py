"""Motion sets named on the command line: ``bundled:NAME``, a folder, or one file of any supported format."""

from __future__ import annotations

from pathlib import Path

from fast_warp.env.tracking import BUNDLED_PREFIX, resolve_motions
from fast_warp.motions.convert import convert_file
from fast_warp.motions.format import Motion, load_motion

CONVERTIBLE = (".csv", ".csv.gz", ".pkl", ".json")


def motion_set_label(spec: str) -> str:
    return spec.removeprefix(BUNDLED_PREFIX) if spec.startswith(BUNDLED_PREFIX) else Path(spec).stem


def _convertible(path: Path) -> list[Path]:
    if path.is_dir():
        return sorted(p for p in path.iterdir() if p.name.lower().endswith(CONVERTIBLE))
    return [path] if path.name.lower().endswith(CONVERTIBLE) else []


def load_motion_set(spec: str) -> list[Motion]:
    """npz motions of ``spec``; raw clips (LAFAN1 CSV, TWIST2/GMT pkl, JSON) are converted on the fly."""
    raw = [] if spec.startswith(BUNDLED_PREFIX) else _convertible(Path(spec).expanduser())
    if raw:
        return [convert_file(p) for p in raw]
    return [load_motion(p) for p in resolve_motions(spec)]


def npz_motion_spec(spec: str, workdir: Path) -> str:
    """A spec the env can load: raw clips are converted into ``workdir`` first."""
    raw = [] if spec.startswith(BUNDLED_PREFIX) else _convertible(Path(spec).expanduser())
    if not raw:
        return spec
    workdir.mkdir(parents=True, exist_ok=True)
    for m in load_motion_set(spec):
        m.save(workdir / f"{m.name}.npz")
    return str(workdir)
