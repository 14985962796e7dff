"""Named, reproducible training corpora: a YAML manifest that selects clips and augments them.

A corpus is annotated on load from the compact source files (G1 Moves' CSVs are 14 MB gzipped;
annotated npz with every body are ~2 KB per frame), so moving one to a GPU machine means moving
the sources and the manifest. Manifest (``fast_warp/data/corpora/*.yaml`` ship with the package;
``--motions corpus:NAME`` names one of those, ``--motions path/to/x.yaml`` any other)::

    name: g1moves_train
    sources:
      - path: g1moves          # folder, file or glob; relative paths start at the motion root
        source: g1moves        # fast_warp.motions.convert.SOURCES preset (format, fps, quat order)
        performers: [B, J]     # rows of the folder's manifest.csv (clip,category,performer) to keep
        include: ["*"]         # clip-name globs to keep (default all) ...
        exclude: []            # ... and to drop
    height_adjust: true        # the paper's 25th-percentile foot-height correction, every clip
    foot_lock: false           # shift the root so planted feet do not slide (fast_warp.motions.footlock)
    augment:                   # the paper's augmentation: speed change + knee perturbation
      copies: 2                # augmented copies per clip, beside the original
      seed: 0
      speed_range: [0.8, 1.25]

The motion root is ``--env.motion_root``, else the ``FAST_WARP_MOTIONS`` environment variable,
else the manifest's own folder. Clips are converted in parallel worker processes.
"""

from __future__ import annotations

import csv
import fnmatch
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np
import yaml

from fast_warp.motions.augment import AugmentConfig, Kinematics, adjust_height, augment_motion
from fast_warp.motions.convert import SOURCES, clip_name, convert_file
from fast_warp.motions.footlock import lock_feet
from fast_warp.motions.format import Motion, MotionFormatError

CORPUS_PREFIX = "corpus:"
MOTION_ROOT_ENV = "FAST_WARP_MOTIONS"
MOTION_ROOT_FLAGS = "train --env.motion_root, adapt --motion_root, eval --motion-root"
CLIP_SUFFIXES = (".csv", ".csv.gz", ".pkl", ".npz", ".json")


@dataclass
class SourceSpec:
    """One source of a corpus manifest: a folder or file, its source tag, performers and glob filters."""

    path: str
    source: str | None = None
    performers: list[str] | None = None
    include: list[str] = field(default_factory=lambda: ["*"])
    exclude: list[str] = field(default_factory=list)


@dataclass
class CorpusAugment:
    """Augmentation of a corpus manifest: augmented copies per clip, seed and the ``AugmentConfig`` ranges."""

    copies: int = 0
    seed: int = 0
    speed_range: tuple[float, float] = (0.8, 1.25)
    knee_range: tuple[float, float] = (-0.15, 0.2)
    knee_variation: float = 0.05


@dataclass
class Corpus:
    """A parsed corpus manifest (YAML): its sources, height adjustment and augmentation."""

    name: str
    sources: list[SourceSpec]
    height_adjust: bool = True
    foot_lock: bool = False  # remove the reference's foot skating by moving its root (motions.footlock)
    augment: CorpusAugment = field(default_factory=CorpusAugment)
    manifest: Path | None = None

    def augment_config(self) -> AugmentConfig:
        """The manifest's augmentation ranges as an ``AugmentConfig``."""
        a = self.augment
        return AugmentConfig(speed_range=tuple(a.speed_range), knee_range=tuple(a.knee_range),
                             knee_variation=a.knee_variation)  # fmt: skip


def corpus_dir() -> Path:
    """Folder of the bundled corpus manifests (``fast_warp/data/corpora``)."""
    return Path(__file__).resolve().parent.parent / "data" / "corpora"


def bundled_corpora() -> list[str]:
    """Names of the bundled corpora (``corpus:NAME``)."""
    return sorted(p.stem for p in corpus_dir().glob("*.yaml"))


def is_corpus_spec(spec: str) -> bool:
    """True when ``spec`` names a corpus (``corpus:NAME`` or a .yaml/.yml manifest)."""
    return spec.startswith(CORPUS_PREFIX) or spec.lower().endswith((".yaml", ".yml"))


def _typed(cls, where: str, data) -> object:
    if not isinstance(data, dict):
        raise MotionFormatError(f"{where}: expected a mapping, got {type(data).__name__}")
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise MotionFormatError(f"{where}: unknown key(s) {unknown}; known: {sorted(known)}")
    return cls(**data)


def load_manifest(spec: str) -> Corpus:
    """Parse and check a manifest named by ``corpus:NAME`` or a path; errors name the file and key."""
    if spec.startswith(CORPUS_PREFIX):
        name = spec.removeprefix(CORPUS_PREFIX)
        path = corpus_dir() / f"{name}.yaml"
        if not path.is_file():
            raise MotionFormatError(f"no bundled corpus {name!r}; bundled: {bundled_corpora()}")
    else:
        path = Path(spec).expanduser()
        if not path.is_file():
            raise MotionFormatError(f"corpus manifest {path} does not exist")
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as e:
        raise MotionFormatError(f"{path}: not a readable YAML manifest: {e}") from None
    where = str(path)
    if not isinstance(data, dict) or not data.get("sources"):
        raise MotionFormatError(f"{where}: a corpus manifest needs a non-empty 'sources' list")
    data = dict(data)
    sources = data.pop("sources")
    if not isinstance(sources, list):
        raise MotionFormatError(f"{where}: 'sources' must be a list")
    srcs = [_typed(SourceSpec, f"{where}: sources[{i}]", s) for i, s in enumerate(sources)]
    for i, s in enumerate(srcs):
        if s.source is not None and s.source not in SOURCES:
            raise MotionFormatError(
                f"{where}: sources[{i}].source {s.source!r} is not one of {tuple(SOURCES)}"
            )
    augment = _typed(CorpusAugment, f"{where}: augment", data.pop("augment", None) or {})
    if not (isinstance(augment.copies, int) and augment.copies >= 0):
        raise MotionFormatError(f"{where}: augment.copies must be a non-negative integer")
    corpus = _typed(Corpus, where, {"name": path.stem, **data, "sources": srcs, "augment": augment})
    for flag in ("height_adjust", "foot_lock"):
        if not isinstance(getattr(corpus, flag), bool):
            raise MotionFormatError(f"{where}: {flag} must be true or false, got {getattr(corpus, flag)!r}")
    corpus.manifest = path
    return corpus


def motion_root(corpus: Corpus, root: str | None) -> Path:
    """Where the corpus's relative paths start: ``root``, $FAST_WARP_MOTIONS, the manifest's folder or cwd."""
    root = root or os.environ.get(MOTION_ROOT_ENV)
    if root:
        return Path(root).expanduser()
    return corpus.manifest.parent if corpus.manifest else Path.cwd()


def _performers(folder: Path) -> dict[str, str]:
    """Map clip -> performer from a G1 Moves style manifest.csv beside the clips."""
    table = folder / "manifest.csv"
    if not table.is_file():
        raise MotionFormatError(
            f"{folder}: 'performers' needs a manifest.csv (clip,category,performer) there"
        )
    with table.open() as f:
        return {row["clip"]: row["performer"] for row in csv.DictReader(f)}


def select_files(corpus: Corpus, root: Path) -> list[tuple[Path, str | None]]:
    """(file, source preset) of every clip the manifest selects, in a stable order."""
    chosen: list[tuple[Path, str | None]] = []
    for i, s in enumerate(corpus.sources):
        base = Path(s.path) if Path(s.path).is_absolute() else root / s.path
        if base.is_dir():
            files = sorted(p for p in base.iterdir() if p.name.lower().endswith(CLIP_SUFFIXES))
        elif base.is_file():
            files = [base]
        else:
            files = sorted(base.parent.glob(base.name)) if base.parent.is_dir() else []
        if not files:
            raise MotionFormatError(
                f"{corpus.manifest}: sources[{i}] {s.path!r}: no clips at {base} (motion root {root}; point "
                f"${MOTION_ROOT_ENV} or the tool's option at the folder that holds the sources: "
                f"{MOTION_ROOT_FLAGS})"
            )
        keep = [
            p
            for p in files
            if any(fnmatch.fnmatch(clip_name(p), g) for g in s.include)
            and not any(fnmatch.fnmatch(clip_name(p), g) for g in s.exclude)
        ]
        if s.performers is not None:
            who = _performers(base if base.is_dir() else base.parent)
            keep = [p for p in keep if who.get(clip_name(p)) in s.performers]
        if not keep:
            raise MotionFormatError(f"{corpus.manifest}: sources[{i}] {s.path!r} selects no clip")
        chosen += [(p, s.source) for p in keep]
    names = [clip_name(p) for p, _ in chosen]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise MotionFormatError(f"{corpus.manifest}: clip names appear twice: {dupes}")
    return chosen


def _height_adjusted(motion: Motion) -> Motion:
    kin = Kinematics.from_motion(motion)
    pos = adjust_height(kin.root_pos, kin.root_quat, kin.joint_pos)
    shift = float(pos[0, 2] - kin.root_pos[0, 2])
    steps = [*kin.preprocessing, f"height: p25 lowest foot point -> 0 m ({100 * shift:+.1f} cm)"]
    out = Kinematics(kin.name, pos, kin.root_quat, kin.joint_pos, kin.fps, steps)
    return out.annotate(source=motion.source, licence=motion.licence, floor_warn_depth=None)


def _load_one(job: tuple[Path, str | None, Corpus, int]) -> list[Motion]:
    """One source clip -> [original (height-adjusted), augmented copies...]."""
    path, source, corpus, index = job
    motion = convert_file(path, source=source, cfg=None)
    if corpus.height_adjust:
        motion = _height_adjusted(motion)
    if corpus.foot_lock:
        motion = lock_feet(motion)
    out = [motion]
    a = corpus.augment
    for k in range(a.copies):
        # One stream per (corpus seed, clip, copy): a clip's copies do not depend on which others load.
        rng = np.random.default_rng([a.seed, index, k])
        out.append(augment_motion(motion, corpus.augment_config(), rng, name_suffix=f"_aug{k}"))
    return out


def load_corpus(spec: str, root: str | None = None, workers: int | None = None) -> list[Motion]:
    """Every motion of the corpus (originals first within each clip, then its augmented copies)."""
    import warnings

    corpus = load_manifest(spec)
    files = select_files(corpus, motion_root(corpus, root))
    jobs = [(p, s, corpus, i) for i, (p, s) in enumerate(files)]
    workers = workers or min(len(jobs), os.cpu_count() or 1, 16)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # floor warnings: the height adjustment handles them
        if workers <= 1:
            results = [_load_one(j) for j in jobs]
        else:
            with ProcessPoolExecutor(workers) as pool:
                results = list(pool.map(_load_one, jobs))
    return [m for group in results for m in group]
