"""Dataset preprocessing and augmentation of the FAST paper (appendix "Dataset preprocessing").

All transforms act on the kinematic description of a clip (root position, root wxyz
quaternion, 29 joint angles at some fps); ``augment_motion`` chains them and re-annotates,
so FK, velocities, CoM, CoP and contact masks are recomputed after the change.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

from fast_warp import robot
from fast_warp.motions.annotate import annotate, forward_kinematics
from fast_warp.motions.format import Motion
from fast_warp.npquat import quat_sign_continuous, quat_slerp
from fast_warp.sim.scene import build_model

_J = robot.JOINT_NAMES.index
# (hip pitch, knee, ankle pitch) joint indices of the left and right leg.
KNEE_CHAINS = tuple(
    (_J(f"{side}_hip_pitch_joint"), _J(f"{side}_knee_joint"), _J(f"{side}_ankle_pitch_joint"))
    for side in ("left", "right")
)


@dataclass
class Kinematics:
    """A clip before annotation: root trajectory and joint angles at ``fps``."""

    name: str
    root_pos: np.ndarray  # (T,3) pelvis origin, world
    root_quat: np.ndarray  # (T,4) wxyz
    joint_pos: np.ndarray  # (T,29) robot.JOINT_NAMES order
    fps: float = 50.0
    preprocessing: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        t = np.shape(self.root_pos)[0] if np.ndim(self.root_pos) == 2 else -1
        for name, width in (("root_pos", 3), ("root_quat", 4), ("joint_pos", robot.NUM_JOINTS)):
            a = np.asarray(getattr(self, name), dtype=np.float64)
            if a.ndim != 2 or a.shape != (t, width) or t < 2:
                expected = f"(T>=2, {width}) with T from root_pos"
                raise ValueError(f"Kinematics {self.name!r}: {name} has shape {a.shape}, expected {expected}")
            if not np.isfinite(a).all():
                raise ValueError(f"Kinematics {self.name!r}: {name} is not finite")
            setattr(self, name, a)
        if not self.fps > 0:
            raise ValueError(f"Kinematics {self.name!r}: fps must be positive, got {self.fps!r}")

    @property
    def num_frames(self) -> int:
        """Number of frames T."""
        return self.root_pos.shape[0]

    @classmethod
    def from_motion(cls, motion: Motion) -> Kinematics:
        """The root pose and joint angles of ``motion`` (its derived quantities are dropped)."""
        root = robot.body_index(robot.ROOT_BODY)
        return cls(
            name=motion.name,
            root_pos=motion.body_pos_w[:, root],
            root_quat=motion.body_quat_w[:, root],
            joint_pos=motion.joint_pos,
            fps=motion.fps,
            preprocessing=list(motion.preprocessing),
        )

    def annotate(self, *, source: str, licence: str, name: str | None = None, **kwargs) -> Motion:
        """Derive the full ``Motion`` (velocities, CoM, CoP, contacts) and tag it with
        ``source``/``licence``.
        """
        return annotate(
            self.root_pos,
            self.root_quat,
            self.joint_pos,
            self.fps,
            name=name or self.name,
            source=source,
            licence=licence,
            preprocessing=list(self.preprocessing),
            **kwargs,
        )


@functools.cache
def joint_limits(fraction: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) of the 29 joints, shrunk about the middle of each range to ``fraction``."""
    lo, hi = build_model().jnt_range[1:].T
    mid, half = (lo + hi) / 2, (hi - lo) / 2 * fraction
    return mid - half, mid + half


def lowest_foot_height(root_pos: np.ndarray, root_quat: np.ndarray, joint_pos: np.ndarray) -> np.ndarray:
    """(T,) height of the lowest foot collision point (either foot) per frame."""
    _, _, _, foot_points = forward_kinematics(root_pos, root_quat, joint_pos)
    return foot_points[..., 2].min(axis=(1, 2))


def adjust_height(
    root_pos: np.ndarray,
    root_quat: np.ndarray,
    joint_pos: np.ndarray,
    target: float = 0.0,
    percentile: float = 25.0,
) -> np.ndarray:
    """Root positions shifted vertically (one offset for the whole clip) so that the given
    percentile over frames of the lowest foot point height equals ``target``."""
    if not 0.0 <= percentile <= 100.0:
        raise ValueError(f"percentile must be in [0, 100], got {percentile}")
    height = lowest_foot_height(root_pos, root_quat, joint_pos)
    out = np.array(root_pos, dtype=np.float64, copy=True)
    out[:, 2] += target - np.percentile(height, percentile)
    return out


def retime(
    root_pos: np.ndarray, root_quat: np.ndarray, joint_pos: np.ndarray, fps: float, factor: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Play the clip ``factor`` times faster (>1 faster, <1 slower) at the same fps.

    The duration becomes (T−1)/fps/factor; positions and joints are interpolated linearly,
    the root rotation by slerp. Root velocities scale by ``factor`` accordingly.
    """
    if not factor > 0 or not np.isfinite(factor):
        raise ValueError(f"retime factor must be a positive number, got {factor!r}")
    num_in = root_pos.shape[0]
    if num_in < 2:
        raise ValueError("retime needs at least 2 frames")
    num_out = max(2, int(round((num_in - 1) / factor)) + 1)
    src = np.minimum(np.arange(num_out) * factor, num_in - 1)  # source frame index (fractional)
    idx = np.minimum(np.floor(src).astype(np.int64), num_in - 2)
    alpha = src - idx
    a = alpha[:, None]
    pos = (1 - a) * root_pos[idx] + a * root_pos[idx + 1]
    joints = (1 - a) * joint_pos[idx] + a * joint_pos[idx + 1]
    quat = quat_sign_continuous(quat_slerp(root_quat[idx], root_quat[idx + 1], alpha))
    return pos, quat, joints


def perturb_knees(joint_pos: np.ndarray, delta: float | np.ndarray) -> np.ndarray:
    """Add ``delta`` to both knees (scalar, (T,) or (T,2) per leg) and subtract delta/2 from hip
    pitch and ankle pitch, so the sum of the sagittal angles, i.e. the foot's pitch relative
    to the pelvis, is unchanged (the G1's three pitch axes are parallel at zero hip roll/yaw)."""
    out = np.array(joint_pos, dtype=np.float64, copy=True)
    t = out.shape[0]
    d = np.asarray(delta, dtype=np.float64)
    if d.ndim == 0:
        d = np.full((t, 2), float(d))
    elif d.shape == (t,):
        d = np.repeat(d[:, None], 2, axis=1)
    elif d.shape != (t, 2):
        raise ValueError(f"knee delta must be a scalar, (T,) or (T,2) with T={t}, got shape {d.shape}")
    lo, hi = joint_limits()
    for leg, (hip, knee, ankle) in enumerate(KNEE_CHAINS):
        # Limit the change, not the result, so the compensation stays exact at the knee stops.
        new_knee = np.clip(out[:, knee] + d[:, leg], lo[knee], hi[knee])
        applied = new_knee - out[:, knee]
        out[:, knee] = new_knee
        out[:, hip] -= applied / 2
        out[:, ankle] -= applied / 2
    return out


@dataclass
class AugmentConfig:
    """Kinematic augmentation ranges: retiming, knee bend offsets and the foot-height adjustment target."""

    speed_range: tuple[float, float] = (0.8, 1.25)  # retime factor, uniform
    knee_range: tuple[float, float] = (-0.15, 0.2)  # rad added to both knees, uniform
    knee_variation: float = 0.05  # rad, amplitude of a slow per-clip sine on top
    height_target: float = 0.0  # m, 25th-percentile lowest foot point after adjustment
    height_percentile: float = 25.0


def augment_motion(
    clip: Motion | Kinematics,
    cfg: AugmentConfig,
    rng: np.random.Generator,
    *,
    name_suffix: str = "_aug",
    source: str | None = None,
    licence: str | None = None,
) -> Motion:
    """Speed change, knee perturbation, height adjustment, then re-annotation (new contacts)."""
    src, lic = "", ""
    if isinstance(clip, Motion):
        src, lic = clip.source, clip.licence
        clip = Kinematics.from_motion(clip)
    steps = list(clip.preprocessing)
    factor = float(rng.uniform(*cfg.speed_range))
    pos, quat, joints = retime(clip.root_pos, clip.root_quat, clip.joint_pos, clip.fps, factor)
    steps.append(f"augment: retimed x{factor:.4f} (slerp root rotation)")
    base = float(rng.uniform(*cfg.knee_range))
    phase, period = rng.uniform(0, 2 * np.pi), rng.uniform(2.0, 6.0)
    t = np.arange(joints.shape[0]) / clip.fps
    delta = base + cfg.knee_variation * np.sin(2 * np.pi * t / period + phase)
    joints = perturb_knees(joints, delta)
    steps.append(f"augment: knees {base:+.4f} rad (±{cfg.knee_variation:g} sine), hip/ankle pitch -delta/2")
    pos = adjust_height(pos, quat, joints, cfg.height_target, cfg.height_percentile)
    steps.append(f"height: p{cfg.height_percentile:g} lowest foot point -> {cfg.height_target:g} m")
    out = Kinematics(clip.name + name_suffix, pos, quat, joints, clip.fps, steps)
    return out.annotate(source=src if source is None else source, licence=lic if licence is None else licence)
