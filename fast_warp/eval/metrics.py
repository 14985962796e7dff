"""Tracking metrics of the FAST paper, accumulated per world on device over whole motions.

Per policy step ``t`` of a world that is still tracking (``active``), with ^ the reference:

- ``mpkpe``  (m):   mean over ``robot.TRACKED_BODIES`` of ‖p_b − p̂_b‖ (global, world frame);
- ``mpjpe``  (rad): mean over the 29 joints of |q_j − q̂_j|;
- ``vel``    (m/s): ‖v_root − v̂_root‖, root (pelvis) linear velocity, world frame;
- ``slip``   (m/s): horizontal speed of each foot in contact, averaged over (frame, foot) samples
  with the foot in contact (a world never in contact has no slip samples: NaN);
- ``mpd``    (m):   horizontal ‖CoM − CoP‖ over frames with a valid CoP (some foot–floor force).

A world's metric is its mean over its tracked frames (until the protocol's first failure, the failing
frame excluded); ``frames`` counts them. ``MetricAccumulator.update`` only adds to device tensors
(no host sync); ``result()`` copies once. ``summarize`` gives mean ± std over motions (population
std), Succ (%) and tracked-frame totals, so short successful segments cannot flatter a method. Each
motion's row also names the checks that ended it (``failure``, e.g. ``ee_height+root_pos``; empty when it
was tracked to the end), so a table says whether a set is lost to falls or to drift.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from fast_warp import robot
from fast_warp.kernels.terminations import REASON_BITS

METRICS: tuple[str, ...] = ("mpkpe", "mpjpe", "vel", "slip", "mpd")
UNITS: dict[str, str] = {"mpkpe": "m", "mpjpe": "rad", "vel": "m/s", "slip": "m/s", "mpd": "m"}
TRACKED = torch.as_tensor(robot.body_indices(robot.TRACKED_BODIES), dtype=torch.long)
_ROOT = robot.body_index(robot.ROOT_BODY)


@dataclass
class FrameSample:
    """Robot and reference quantities of W worlds at one policy step (any float dtype, one device)."""

    body_pos: torch.Tensor  # (W, 30, 3) m, robot.BODY_NAMES order
    ref_body_pos: torch.Tensor  # (W, 30, 3)
    joint_pos: torch.Tensor  # (W, 29) rad
    ref_joint_pos: torch.Tensor  # (W, 29)
    root_lin_vel: torch.Tensor  # (W, 3) m/s, pelvis origin, world frame
    ref_root_lin_vel: torch.Tensor  # (W, 3)
    foot_contact: torch.Tensor  # (W, 2) 0/1 left, right
    foot_speed_xy: torch.Tensor  # (W, 2) m/s horizontal foot speed (masked by contact here)
    com: torch.Tensor  # (W, 3) m
    cop: torch.Tensor  # (W, 3) m
    cop_valid: torch.Tensor  # (W,) 0/1


_SUMS = ("frames", "mpkpe", "mpjpe", "vel", "slip", "slip_n", "mpd", "mpd_n")


class MetricAccumulator:
    """Per-world running sums (float64, on ``device``) of the per-frame errors of active worlds."""

    def __init__(self, num_worlds: int, device: torch.device | str = "cpu"):
        self.num_worlds = num_worlds
        self.device = torch.device(device)
        self.sums = torch.zeros(len(_SUMS), num_worlds, dtype=torch.float64, device=self.device)
        self.failed = torch.zeros(num_worlds, dtype=torch.bool, device=self.device)
        self.completed = torch.zeros(num_worlds, dtype=torch.bool, device=self.device)
        self.reason = torch.zeros(num_worlds, dtype=torch.int32, device=self.device)
        self._tracked = TRACKED.to(self.device)

    @property
    def active(self) -> torch.Tensor:
        """Worlds still tracking: neither failed nor completed."""
        return ~(self.failed | self.completed)

    def update(self, s: FrameSample, active: torch.Tensor | None = None) -> None:
        """Add one frame's errors for worlds ``active`` (default: ``self.active``)."""
        a = (self.active if active is None else active & self.active).to(torch.float64)
        f64 = lambda x: x.to(torch.float64)  # noqa: E731
        kpe = (
            (f64(s.body_pos[:, self._tracked]) - f64(s.ref_body_pos[:, self._tracked])).norm(dim=-1).mean(-1)
        )
        jpe = (f64(s.joint_pos) - f64(s.ref_joint_pos)).abs().mean(-1)
        vel = (f64(s.root_lin_vel) - f64(s.ref_root_lin_vel)).norm(dim=-1)
        contact = f64(s.foot_contact)
        slip = (f64(s.foot_speed_xy) * contact).sum(-1)
        mpd_valid = f64(s.cop_valid)
        mpd = (f64(s.com[:, :2]) - f64(s.cop[:, :2])).norm(dim=-1) * mpd_valid
        per_frame = torch.stack([torch.ones_like(kpe), kpe, jpe, vel, slip, contact.sum(-1), mpd, mpd_valid])
        self.sums += per_frame * a

    def end_step(
        self, failed: torch.Tensor, completed: torch.Tensor, reason: torch.Tensor | None = None
    ) -> None:
        """Mark worlds that failed (first failure wins) or completed their motion this step."""
        new_fail = failed & self.active
        self.failed |= new_fail
        if reason is not None:
            self.reason = torch.where(new_fail, reason.to(torch.int32), self.reason)
        self.completed |= completed & self.active

    def result(self) -> dict[str, np.ndarray]:
        """Per-world numpy arrays: ``frames``, ``success`` and each metric's per-world mean (NaN if empty)."""
        s = self.sums.cpu().numpy()
        d = dict(zip(_SUMS, s, strict=True))
        with np.errstate(invalid="ignore", divide="ignore"):
            out = {k: d[k] / d["frames"] for k in ("mpkpe", "mpjpe", "vel")}
            out["slip"] = d["slip"] / d["slip_n"]
            out["mpd"] = d["mpd"] / d["mpd_n"]
        out["frames"] = d["frames"].astype(np.int64)
        out["success"] = (self.completed & ~self.failed).cpu().numpy()
        out["reason"] = self.reason.cpu().numpy()
        return out


@dataclass
class MotionSetResult:
    """Mean ± std over motions of one method on one motion set."""

    method: str
    motion_set: str
    protocol: str
    num_motions: int
    succ: float  # % of motions tracked to the end
    mean: dict[str, float]
    std: dict[str, float]
    frames_tracked: int
    frames_total: int
    per_motion: list[dict] = field(default_factory=list)
    nonfinite_actions: int = 0  # policy steps (world x step) whose action held NaN/inf: a diverged policy

    def to_dict(self) -> dict:
        """Plain dict of the fields (JSON-serialisable; ``MotionSetResult(**d)`` restores it)."""
        return dict(self.__dict__)


def failure_names(bits: int) -> str:
    """The checks of a ``REASON_BITS`` mask, joined by '+' in ``REASON_BITS`` order ('' for none)."""
    return "+".join(name for name, bit in REASON_BITS.items() if int(bits) & bit)


def failure_counts(result: MotionSetResult) -> dict[str, int]:
    """How many motions of ``result`` each check ended (a motion failing two checks counts for both;
    ``incomplete``: neither failed nor finished)."""
    counts = dict.fromkeys([*REASON_BITS, "incomplete"], 0)
    for row in result.per_motion:
        for name in filter(None, row.get("failure", "").split("+")):
            counts[name] += 1
    return {name: n for name, n in counts.items() if n}


def combine_segments(per_world: dict[str, np.ndarray], motion_of_world: np.ndarray, num_motions: int) -> dict:
    """Merge worlds playing segments of one motion: frame-weighted means; success = all segments;
    ``reason`` (if given per world) = the checks that failed in any of its segments."""
    out = {"frames": np.zeros(num_motions, np.int64), "success": np.ones(num_motions, bool)}
    if "reason" in per_world:
        out["reason"] = np.zeros(num_motions, np.int64)
    for k in METRICS:
        out[k] = np.full(num_motions, np.nan)
    for m in range(num_motions):
        idx = np.flatnonzero(motion_of_world == m)
        fr = per_world["frames"][idx].astype(np.float64)
        out["frames"][m] = int(fr.sum())
        out["success"][m] = bool(per_world["success"][idx].all())
        if "reason" in per_world:
            out["reason"][m] = int(np.bitwise_or.reduce(per_world["reason"][idx].astype(np.int64), initial=0))
        for k in METRICS:
            v = per_world[k][idx]
            ok = np.isfinite(v) & (fr > 0)
            if ok.any():
                out[k][m] = float(np.sum(v[ok] * fr[ok]) / np.sum(fr[ok]))
    return out


def summarize(
    per_motion: dict[str, np.ndarray],
    names: list[str],
    frames_total: np.ndarray,
    method: str,
    motion_set: str,
    protocol: str,
) -> MotionSetResult:
    """Succ and mean ± std over motions (NaN entries, e.g. no contact ever, are left out)."""
    mean, std = {}, {}
    for k in METRICS:
        v = per_motion[k][np.isfinite(per_motion[k])]
        mean[k] = float(v.mean()) if v.size else float("nan")
        std[k] = float(v.std()) if v.size else float("nan")
    reason = per_motion.get("reason")

    def failure(i: int) -> str:
        if reason is None or per_motion["success"][i]:
            return ""
        return failure_names(reason[i]) or "incomplete"  # neither failed nor finished (steps cut short)

    rows = [
        {"motion": n, "success": bool(per_motion["success"][i]), "frames": int(per_motion["frames"][i]),
         "frames_total": int(frames_total[i]), **{k: float(per_motion[k][i]) for k in METRICS},
         "failure": failure(i)}
        for i, n in enumerate(names)
    ]  # fmt: skip
    return MotionSetResult(
        method=method,
        motion_set=motion_set,
        protocol=protocol,
        num_motions=len(names),
        succ=100.0 * float(np.mean(per_motion["success"])) if len(names) else float("nan"),
        mean=mean,
        std=std,
        frames_tracked=int(np.sum(per_motion["frames"])),
        frames_total=int(np.sum(frames_total)),
        per_motion=rows,
    )
