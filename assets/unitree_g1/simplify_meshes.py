"""Regenerate the decimated visual meshes from mjlab's G1 STL files.

Usage: python assets/unitree_g1/simplify_meshes.py SRC_DIR [--ratio 0.1]

SRC_DIR is ``mjlab/asset_zoo/robots/unitree_g1/xmls/assets`` from the mjlab 1.6.0 wheel.
Visual meshes only: collisions use the MJCF's capsules and inertias are explicit, so
decimation changes nothing the physics sees.
"""

from __future__ import annotations

import argparse
import struct
from pathlib import Path

import numpy as np


def read_stl(path: Path) -> tuple[np.ndarray, np.ndarray]:
    data = path.read_bytes()
    (n,) = struct.unpack_from("<I", data, 80)
    tri = np.frombuffer(
        data, dtype=np.dtype([("n", "<3f4"), ("v", "<9f4"), ("a", "<u2")]), count=n, offset=84
    )
    verts = tri["v"].reshape(-1, 3).astype(np.float64)
    uniq, inverse = np.unique(np.round(verts, 6), axis=0, return_inverse=True)
    return uniq, inverse.reshape(-1, 3)


def write_stl(path: Path, verts: np.ndarray, faces: np.ndarray) -> None:
    tri = verts[faces]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    rec = np.zeros(len(faces), dtype=np.dtype([("n", "<3f4"), ("v", "<9f4"), ("a", "<u2")]))
    rec["n"] = normals
    rec["v"] = tri.reshape(-1, 9)
    path.write_bytes(b"fast_warp decimated".ljust(80, b" ") + struct.pack("<I", len(faces)) + rec.tobytes())


def main() -> None:
    import fast_simplification

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("src", type=Path)
    ap.add_argument("--ratio", type=float, default=0.1, help="fraction of triangles kept")
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "meshes")
    args = ap.parse_args()
    args.out.mkdir(exist_ok=True)
    for stl in sorted(args.src.glob("*.STL")):
        v, f = read_stl(stl)
        keep = max(200, int(len(f) * args.ratio)) / len(f)
        v2, f2 = fast_simplification.simplify(v.astype(np.float32), f.astype(np.int32), 1.0 - min(keep, 1.0))
        write_stl(args.out / stl.name, v2, f2)
        print(f"{stl.name}: {len(f)} -> {len(f2)} triangles")


if __name__ == "__main__":
    main()
