"""Which self-collision geom pairs come close in a motion set: the list ``collisions=corpus`` keeps.

    python -m fast_warp.sim.contact_pairs --motions corpus:g1moves_train --motion-root ~/motions \\
        --out fast_warp/data/contact_pairs_g1moves.yaml
    python -m fast_warp.sim.contact_pairs --motions corpus:g1moves_m --motion-root ~/motions \\
        --check fast_warp/data/contact_pairs_g1moves.yaml     # close pairs of M the list lacks

Each reference frame is posed kinematically in CPU MuJoCo (qpos from the pelvis pose and joint
angles, ``mj_kinematics``) and ``mj_collision`` runs on the ``full`` scene with every collision
geom's margin set to ``--margin``: a contact then means two geoms are closer than the margin. MuJoCo's
own filters (parent-child, the MJCF's excludes) apply, as in simulation. A pair is counted once per
frame it is close in; the floor is left out (every mode keeps floor contacts).
"""

from __future__ import annotations

import argparse
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np
import yaml

GeomPair = tuple[str, str]  # sorted geom names


@dataclass
class PairList:
    """Self-collision geom pairs with the number of checked frames each was within ``margin``."""

    geom_pairs: dict[GeomPair, int]
    frames: int = 0  # frames checked
    margin: float = 0.02  # m
    motions: str = ""
    stride: int = 1
    clips: int = 0
    notes: list[str] = field(default_factory=list)


def load_pairs(path: str | Path) -> PairList:
    """The pair list written by ``save_pairs`` (``geom_pairs``: ``[geom1, geom2, frames]`` rows)."""
    data = yaml.safe_load(Path(path).read_text())
    if not isinstance(data, dict) or not isinstance(data.get("geom_pairs"), list):
        raise ValueError(f"{path}: not a contact pair list (no geom_pairs list)")
    pairs = {}
    for row in data["geom_pairs"]:
        if not (isinstance(row, list) and len(row) == 3):
            raise ValueError(f"{path}: geom_pairs row {row!r} is not [geom1, geom2, frames]")
        pairs[tuple(sorted(map(str, row[:2])))] = int(row[2])
    keys = ("frames", "margin", "motions", "stride", "clips")
    return PairList(pairs, **{k: data[k] for k in keys if k in data})


def save_pairs(pairs: PairList, path: str | Path, command: str = "") -> Path:
    from fast_warp.atomic import atomic_write_text

    rows = sorted(pairs.geom_pairs.items(), key=lambda kv: (-kv[1], kv[0]))
    head = "# Self-collision geom pairs closer than `margin` (m) in the reference motions, with the number\n"
    head += "# of checked frames (out of `frames`) each was close in.\n"
    head += "# collisions=corpus keeps every body pair named here (fast_warp.sim.scene); regenerate with:\n"
    head += f"# {command}\n" if command else ""
    body = {
        "motions": pairs.motions,
        "clips": pairs.clips,
        "frames": pairs.frames,
        "stride": pairs.stride,
        "margin": pairs.margin,
        "geom_pairs": [[a, b, n] for (a, b), n in rows],
    }
    return atomic_write_text(path, head + yaml.safe_dump(body, sort_keys=False, default_flow_style=None))


def margin_model(margin: float) -> mujoco.MjModel:
    """The ``full`` scene with ``margin`` on every collision geom: contacts = pairs within ``margin``."""
    from fast_warp.sim.scene import SceneConfig, build_model

    model = build_model(SceneConfig(collisions="full"))
    collides = (model.geom_contype > 0) | (model.geom_conaffinity > 0)
    model.geom_margin[collides] = margin  # MuJoCo takes the larger margin of the two geoms
    return model


def close_pairs(model: mujoco.MjModel, qpos: Iterable[np.ndarray]) -> tuple[Counter[GeomPair], int]:
    """Frames in which each robot geom pair is in contact (within the model's margins); frames seen."""
    data = mujoco.MjData(model)
    names = [model.geom(i).name for i in range(model.ngeom)]
    robot = model.geom_bodyid > 0  # the floor belongs to the world body
    counts: Counter[GeomPair] = Counter()
    frames = 0
    for q in qpos:
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        mujoco.mj_collision(model, data)
        g = data.contact.geom[: data.ncon]
        g = g[robot[g[:, 0]] & robot[g[:, 1]]]
        counts.update({tuple(sorted((names[a], names[b]))) for a, b in g})  # once per frame
        frames += 1
    return counts, frames


def motion_qpos(motion, stride: int = 1) -> np.ndarray:
    """(T/stride, 36) qpos of a reference motion: pelvis position and wxyz quaternion, joint angles."""
    sl = slice(None, None, stride)
    return np.concatenate([motion.body_pos_w[sl, 0], motion.body_quat_w[sl, 0], motion.joint_pos[sl]], 1)


def corpus_pairs(spec: str, motion_root: str | None, margin: float, stride: int) -> PairList:
    from fast_warp.motions.sets import load_motions

    motions = load_motions(spec, motion_root)
    qpos = (q for m in motions for q in motion_qpos(m, stride))
    counts, frames = close_pairs(margin_model(margin), qpos)
    return PairList(dict(counts), frames, margin, spec, stride, len(motions))


def candidate_pairs(mjm: mujoco.MjModel) -> dict[str, int]:
    """Geom pairs mujoco-warp's broadphase tests each step (its static list after contype/conaffinity,
    parent-child and exclude filtering, ``put_model``): floor pairs, robot-robot pairs, and MuJoCo's
    ``npair`` (explicit ``<pair>``s), ``nexclude``."""
    import mujoco_warp as mjw
    import warp as wp

    from fast_warp.first_run import init_warp

    init_warp()
    with wp.ScopedDevice("cpu"):
        g = mjw.put_model(mjm).nxn_geom_pair_filtered
    g = np.asarray(g.numpy() if hasattr(g, "numpy") else g)
    floor = (mjm.geom_bodyid[g[:, 0]] == 0) | (mjm.geom_bodyid[g[:, 1]] == 0)
    return dict(floor=int(floor.sum()), self=int((~floor).sum()), npair=mjm.npair, nexclude=mjm.nexclude)


def mode_table(pairs_file: Path) -> str:
    """Candidate pairs of each collision mode (``corpus`` with ``pairs_file``)."""
    from fast_warp.sim.scene import COLLISION_MODES, SceneConfig, build_model

    lines = [f"mode   | floor pairs | self pairs | nexclude | npair   (corpus: {pairs_file})"]
    for mode in COLLISION_MODES:
        c = candidate_pairs(build_model(SceneConfig(collisions=mode, contact_pairs=pairs_file)))
        lines.append(f"{mode:<6} | {c['floor']:>11} | {c['self']:>10} | {c['nexclude']:>8} | {c['npair']:>5}")
    return "\n".join(lines)


def kept_body_pairs(model: mujoco.MjModel, listed: Iterable[GeomPair]) -> set[frozenset[str]]:
    """The body pairs ``collisions=corpus`` keeps for the geom pairs ``listed``."""
    body = {model.geom(i).name: model.body(model.geom_bodyid[i]).name for i in range(model.ngeom)}
    return {frozenset((body[a], body[b])) for a, b in listed}


def report(pairs: PairList, model: mujoco.MjModel, listed: set[GeomPair] | None = None) -> str:
    """The close pairs, most frequent first; with ``listed``, how ``collisions=corpus`` treats each
    pair not in it: kept (its two bodies have a listed pair) or ignored (no contact at all)."""
    kept = kept_body_pairs(model, listed or ())
    body = {model.geom(i).name: model.body(model.geom_bodyid[i]).name for i in range(model.ngeom)}
    out = [f"{pairs.motions}: {pairs.clips} clips, {pairs.frames} frames checked (every {pairs.stride}), "
           f"margin {pairs.margin * 100:g} cm: {len(pairs.geom_pairs)} geom pairs close"]  # fmt: skip
    missing = {"kept": 0, "ignored": 0}
    for (a, b), n in sorted(pairs.geom_pairs.items(), key=lambda kv: (-kv[1], kv[0])):
        mark = ""
        if listed is not None and (a, b) not in listed:
            how = "kept" if frozenset((body[a], body[b])) in kept else "ignored"
            missing[how] += 1
            mark = (
                f"   <- not listed; corpus mode: {'kept (body pair listed)' if how == 'kept' else 'IGNORED'}"
            )
        out.append(f"  {n:>7} ({100 * n / max(pairs.frames, 1):6.2f} %)  {a} - {b}{mark}")
    if listed is not None:
        n_missing = missing["kept"] + missing["ignored"]
        out.append(f"{n_missing} close pair(s) not in the list: {missing['kept']} kept through their body "
                   f"pair, {missing['ignored']} ignored by collisions=corpus")  # fmt: skip
    return "\n".join(out)


def main(argv: Sequence[str] | None = None) -> None:
    p = argparse.ArgumentParser(
        prog="python -m fast_warp.sim.contact_pairs",
        description=__doc__.replace("``", ""),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--motions", required=True, help="motion spec: corpus:NAME, a folder, a file")
    p.add_argument("--motion-root", default=None, help="where a corpus's relative paths start")
    p.add_argument(
        "--margin", type=float, default=0.02, help="m; a pair closer than this counts (default 0.02)"
    )
    p.add_argument("--stride", type=int, default=1, help="check every Nth frame (default 1: all)")
    p.add_argument("--out", default=None, help="write the pair list (YAML) here")
    p.add_argument("--check", default=None, help="a pair list: mark the close pairs it lacks")
    args = p.parse_args(argv)
    if args.stride < 1 or not args.margin >= 0:
        p.error("--stride must be >= 1 and --margin >= 0")
    from fast_warp.sim.scene import CONTACT_PAIRS_YAML

    pairs = corpus_pairs(args.motions, args.motion_root, args.margin, args.stride)
    listed = set(load_pairs(args.check).geom_pairs) if args.check else None
    print(report(pairs, margin_model(args.margin), listed))
    if args.out:
        cmd = f"python -m fast_warp.sim.contact_pairs --motions {args.motions}"
        cmd += f" --motion-root {args.motion_root}" if args.motion_root else ""
        cmd += f" --margin {args.margin:g} --stride {args.stride} --out {args.out}"
        print(f"written to {save_pairs(pairs, args.out, cmd)}")
    table_file = Path(args.out or args.check or CONTACT_PAIRS_YAML)
    if table_file.is_file():
        print(
            "\ncandidate geom pairs per collision mode (mujoco-warp's broadphase list):\n"
            + mode_table(table_file)
        )


if __name__ == "__main__":
    main()
