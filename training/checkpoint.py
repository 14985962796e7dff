"""fast_warp checkpoints: rsl-rl's saved state plus everything needed to deploy or resume.

A checkpoint is a ``torch.save`` dict with rsl-rl's keys (``actor_state_dict``, ``critic_state_dict``,
``optimizer_state_dict``, ``iter``, ``infos``) and ours: ``format_version``, ``config`` (full run config),
``obs_layouts``, ``obs_dims`` ({"actor", "critic", "actions"}), ``robot`` (joint order, default pose, gains,
action scale) and ``rng`` (torch RNG states). Writes are atomic: a crash leaves the old file intact.
"""

from __future__ import annotations

import contextlib
import io
import os
import tempfile
from pathlib import Path

import torch

from fast_warp import robot
from fast_warp.atomic import ordinary_mode

FORMAT_VERSION = 1


class CheckpointError(RuntimeError):
    """A checkpoint is missing, unreadable or incompatible with the current setup."""


def robot_metadata() -> dict:
    """Joint names, default pose, PD gains and action scale of the G1, stored with every checkpoint."""
    return {
        "joint_names": list(robot.JOINT_NAMES),
        "default_joint_pos": robot.DEFAULT_JOINT_POS.tolist(),
        "stiffness": robot.STIFFNESS.tolist(),
        "damping": robot.DAMPING.tolist(),
        "action_scale": robot.ACTION_SCALE.tolist(),
    }


def atomic_torch_save(obj: object, path: str | os.PathLike) -> Path:
    """``torch.save`` to a temp file in the same directory, fsync, then ``os.replace`` (atomic on POSIX)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        ordinary_mode(tmp)  # mkstemp creates 0600
        with os.fdopen(fd, "wb") as f:
            torch.save(obj, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    # Persist the rename itself (directory entry) so a power loss cannot undo it.
    with contextlib.suppress(OSError):
        dir_fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
    return path


def save_checkpoint(
    path: str | os.PathLike,
    state: dict,
    *,
    config: dict,
    obs_layouts: dict | None,
    obs_dims: dict[str, int],
) -> Path:
    """Atomically write rsl-rl ``state`` (``alg.save()`` + ``iter``/``infos``) with fast_warp metadata."""
    rng = {"torch": torch.get_rng_state()}
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        rng["cuda"] = torch.cuda.get_rng_state_all()
    data = {
        **state,
        "format_version": FORMAT_VERSION,
        "config": config,
        "obs_layouts": obs_layouts,
        "obs_dims": dict(obs_dims),
        "robot": robot_metadata(),
        "rng": rng,
    }
    return atomic_torch_save(data, path)


PART_SUFFIX = ".part"


def part_paths(path: str | os.PathLike) -> list[Path]:
    """``X.pt.part000``, ``X.pt.part001``, ... beside ``X.pt`` (written by ``split_checkpoint``)."""
    path = Path(path)
    return sorted(path.parent.glob(f"{path.name}{PART_SUFFIX}[0-9][0-9][0-9]"))


def split_checkpoint(path: str | os.PathLike, part_mib: float = 16.0) -> list[Path]:
    """Cut a checkpoint file into parts of at most ``part_mib`` MiB (for size-limited transfers);
    ``load_checkpoint(path)`` reads the parts when ``path`` itself is absent."""
    path = Path(path)
    size = int(part_mib * 2**20)
    if size < 1:
        raise CheckpointError(f"part size must be positive, got {part_mib} MiB")
    raw = path.read_bytes()
    for old in part_paths(path):
        old.unlink()
    parts = []
    for i in range(0, max(len(raw), 1), size):
        part = path.with_name(f"{path.name}{PART_SUFFIX}{i // size:03d}")
        part.write_bytes(raw[i : i + size])
        parts.append(part)
    return parts


def _read_bytes(path: Path) -> bytes:
    if path.is_file():
        return path.read_bytes()
    parts = part_paths(path)
    if not parts:
        raise CheckpointError(f"checkpoint not found: {path} (nor its parts {path.name}{PART_SUFFIX}NNN)")
    numbers = [int(p.name[-3:]) for p in parts]
    if numbers != list(range(len(parts))):
        raise CheckpointError(f"checkpoint parts of {path} are incomplete: have {numbers}")
    return b"".join(p.read_bytes() for p in parts)


def load_checkpoint(
    path: str | os.PathLike, *, expected_obs_dims: dict[str, int] | None = None, map_location: str = "cpu"
) -> dict:
    """Load and validate a checkpoint; raises ``CheckpointError`` with a readable reason."""
    path = Path(path)
    raw = _read_bytes(path)
    try:
        # weights_only: tensors and plain containers only; a pickled callable (os.system, ...) is refused
        # before it can run. Everything save_checkpoint writes (configs, optimizer state, RNG) fits.
        data = torch.load(io.BytesIO(raw), map_location=map_location, weights_only=True)
    except Exception as e:  # truncated, foreign or hostile file
        raise CheckpointError(f"cannot read checkpoint {path}: {type(e).__name__}: {e}") from e
    if not isinstance(data, dict) or "format_version" not in data:
        raise CheckpointError(f"{path} is not a fast_warp checkpoint (no format_version)")
    from fast_warp.training.safe_classes import allowed_config  # (imports this module)

    if "config" in data:  # stored model configs name only the project's classes (earlier names upgraded)
        data["config"] = allowed_config(data["config"], str(path))
    if data["format_version"] != FORMAT_VERSION:
        raise CheckpointError(
            f"{path} has checkpoint format {data['format_version']}, this code reads format {FORMAT_VERSION}"
        )
    missing = [
        k
        for k in ("actor_state_dict", "critic_state_dict", "optimizer_state_dict", "obs_dims")
        if k not in data
    ]
    data["actor_state_dict"] = _as_float32(data.get("actor_state_dict"))
    data["critic_state_dict"] = _as_float32(data.get("critic_state_dict"))
    if missing:
        raise CheckpointError(f"{path} lacks {missing}")
    if expected_obs_dims is not None:
        bad = {
            k: (data["obs_dims"].get(k), v)
            for k, v in expected_obs_dims.items()
            if data["obs_dims"].get(k) != v
        }
        if bad:
            detail = ", ".join(f"{k}: checkpoint {a} vs env {b}" for k, (a, b) in bad.items())
            raise CheckpointError(f"{path} does not match the current env ({detail})")
    joints = data.get("robot", {}).get("joint_names")
    if joints is not None and list(joints) != list(robot.JOINT_NAMES):
        raise CheckpointError(f"{path} was trained with a joint order other than robot.JOINT_NAMES")
    return data


def _as_float32(state: dict | None) -> dict | None:
    """Slim (fp16) checkpoints store half-precision weights; models run in float32."""
    if state is None:
        return None
    return {k: v.float() if torch.is_tensor(v) and v.dtype == torch.float16 else v for k, v in state.items()}


def slim_checkpoint(path: str | os.PathLike, out: str | os.PathLike, half: bool = True) -> Path:
    """Write a deployable copy of a checkpoint: fp16 weights (``half``), no Adam moments (≈ 1/6 of the size).

    Everything else is kept (config, layouts, robot metadata, iteration); the optimizer entry keeps
    only its learning rate, which adaptation starts from. Resuming from a slim checkpoint restarts Adam.
    """
    data = load_checkpoint(path)
    for key in ("actor_state_dict", "critic_state_dict"):
        if half:
            data[key] = {k: v.half() if v.is_floating_point() else v for k, v in data[key].items()}
    lr = data["optimizer_state_dict"]["param_groups"][0]["lr"]
    data["optimizer_state_dict"] = {"state": {}, "param_groups": [{"lr": lr}]}
    data["slim"] = True
    data.pop("rng", None)
    data.pop("env_state", None)
    return atomic_torch_save(data, out)


def restore_rng(data: dict) -> None:
    """Restore the torch RNG states saved with a checkpoint (no-op if absent)."""
    rng = data.get("rng") or {}
    if "torch" in rng:
        torch.set_rng_state(rng["torch"].cpu())
    if "cuda" in rng and torch.cuda.is_available():
        torch.cuda.set_rng_state_all([s.cpu() for s in rng["cuda"]])


def main(argv: list[str] | None = None) -> None:
    """``python -m fast_warp.training.checkpoint slim IN.pt OUT.pt`` (fp16 copy without Adam state) or
    ``split IN.pt [--part-mib 16]`` (parts IN.pt.part000... that load like the file itself)."""
    import argparse

    ap = argparse.ArgumentParser(
        prog="python -m fast_warp.training.checkpoint", description=main.__doc__.replace("``", "")
    )
    sub = ap.add_subparsers(dest="command", required=True)
    slim = sub.add_parser("slim", help="fp16 weights, no Adam moments (deployable, warm start)")
    slim.add_argument("src", help="checkpoint to read (.pt)")
    slim.add_argument("dst", help="slim checkpoint to write (.pt)")
    split = sub.add_parser("split", help="cut a checkpoint into parts of at most --part-mib MiB")
    split.add_argument("src", help="checkpoint to cut into parts (.pt)")
    split.add_argument("--part-mib", type=float, default=16.0)
    args = ap.parse_args(argv)
    size = lambda p: f"{Path(p).stat().st_size / 1e6:.1f} MB"  # noqa: E731
    try:
        if args.command == "slim":
            out = slim_checkpoint(args.src, args.dst)
            print(f"{args.src} -> {out} ({size(out)})")
        else:
            parts = split_checkpoint(args.src, args.part_mib)
            print(
                f"{args.src} ({size(args.src)}) -> {len(parts)} part(s): {', '.join(p.name for p in parts)}"
            )
    except (CheckpointError, OSError) as e:
        raise SystemExit(f"error: {e}") from None


if __name__ == "__main__":
    main()
