"""Motion sets named on the command line, in one place for train, eval and adapt.

A spec is ``bundled:stable|lowq`` (the shipped procedural clips), ``corpus:NAME`` or a ``.yaml``
manifest (``fast_warp.motions.corpus``), a folder (every supported clip in it: motion npz and raw
CSV/pickle/JSON alike), or one file of any supported format. Exactly the clips named are loaded:
nothing is converted into, or read back from, an output folder.
"""

from __future__ import annotations

import functools
import zipfile
from pathlib import Path

from fast_warp.motions.convert import clip_name, convert_file
from fast_warp.motions.corpus import (
    CLIP_SUFFIXES,
    is_corpus_spec,
    load_corpus,
    load_manifest,
    select_files,
)
from fast_warp.motions.corpus import motion_root as corpus_motion_root
from fast_warp.motions.format import Motion, MotionFormatError, load_motion

BUNDLED_PREFIX = "bundled:"


def motion_set_label(spec: str) -> str:
    """Short label of a motion spec for reports: the bundled/corpus name, or the file/folder name."""
    for prefix in (BUNDLED_PREFIX, "corpus:"):
        if spec.startswith(prefix):
            return spec.removeprefix(prefix)
    return Path(spec).name.removesuffix(".gz").rsplit(".", 1)[0] if Path(spec).is_file() else Path(spec).name


def motion_files(spec: str) -> list[Path]:
    """The clip files of a bundled set, a folder or a file (not a corpus); errors name the spec."""
    if spec.startswith(BUNDLED_PREFIX):
        from fast_warp.motions.synth import bundled_motion_dir

        path = bundled_motion_dir(spec.removeprefix(BUNDLED_PREFIX))
    else:
        path = Path(spec).expanduser()
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.is_file() and p.name.lower().endswith(CLIP_SUFFIXES))
        if not files:
            raise MotionFormatError(
                f"motion set {spec!r} is empty: no clips ({', '.join(CLIP_SUFFIXES)}) in {path}"
            )
    elif path.is_file():
        files = [path]
    else:
        raise MotionFormatError(f"motion set {spec!r}: {path} does not exist")
    names = [clip_name(p) for p in files]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise MotionFormatError(
            f"motion set {spec!r}: several files hold the clip(s) {dupes} (e.g. npz and csv)"
        )
    return files


def find_motion_files(spec: str, motion_root: str | None = None) -> list[Path]:
    """The clip files ``spec`` names, corpus sources included, without reading any clip: a CLI checks
    this before it builds the simulator, so a missing or empty source fails in a second, not after the
    kernel compilation."""
    if is_corpus_spec(spec):
        corpus = load_manifest(spec)
        return [p for p, _ in select_files(corpus, corpus_motion_root(corpus, motion_root))]
    return motion_files(spec)


def _load_file(path: Path) -> Motion:
    """Our motion npz (it has a ``meta`` entry) loads as is; anything else, mjlab npz included, converts."""
    if path.name.lower().endswith(".npz") and _has_meta(path):
        return load_motion(path)
    return convert_file(path)


def _has_meta(path: Path) -> bool:
    try:
        with zipfile.ZipFile(path) as z:  # the zip directory only: no array is read
            return "meta.npy" in z.namelist()
    except (OSError, zipfile.BadZipFile):
        return True  # let load_motion name the problem


@functools.lru_cache(maxsize=8)
def _cached_corpus(spec: str, root: str | None, stamp: float) -> tuple[Motion, ...]:
    return tuple(load_corpus(spec, root))


def load_motions(spec: str, motion_root: str | None = None) -> list[Motion]:
    """Every motion of ``spec`` (see the module docstring), validated, in a stable order."""
    if is_corpus_spec(spec):
        manifest = load_manifest(spec).manifest
        return list(_cached_corpus(spec, motion_root, manifest.stat().st_mtime))
    return [_load_file(p) for p in motion_files(spec)]
