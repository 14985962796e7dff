"""Atomic npz writing shared by motion files and rollouts."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np

from fast_warp.atomic import ordinary_mode


def atomic_savez(path: str | os.PathLike, meta: dict, arrays: dict[str, np.ndarray]) -> Path:
    """Write ``arrays`` plus a JSON ``meta`` string as a compressed npz: a temp file in the same
    folder, then ``os.replace``, so readers never see a half-written file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        ordinary_mode(tmp)  # mkstemp creates 0600
        with os.fdopen(fd, "wb") as f:
            np.savez_compressed(f, meta=np.array(json.dumps(meta)), **arrays)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path
