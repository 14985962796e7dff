"""Low-quality variants of clean clips, emulating references estimated from video or text.

Degradations, applied in this order to the root trajectory and joints: temporal glitches
(repeated and dropped frames, a slow time warp), a constant lean error (pelvis tilt), unstable
CoM (the whole body tipped about the ground point under its CoM, pushing the CoM toward and
past the support edge), a root height offset (floating feet), foot skating (a slow horizontal root
drift that slides planted feet) and band-limited jitter on joints and root; finally the floor fix
lifts the root wherever a sole would sink below the floor. Magnitudes and the measurements behind
them (the bundled base tracks ~40 % of the clips): docs/dataset.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fast_warp.motions.annotate import forward_kinematics
from fast_warp.motions.augment import Kinematics, joint_limits
from fast_warp.npquat import (
    quat_from_rotvec,
    quat_mul,
    quat_normalize,
    quat_rotate,
    quat_sign_continuous,
    quat_slerp,
)


@dataclass
class LowQualityConfig:
    """Artefacts of a degraded clip: jitter, foot skating, repeated/dropped frames, time warp,
    lean, tipping.
    """

    joint_jitter: float = 0.01  # rad, std of band-limited joint noise
    root_jitter: float = 0.01  # m, std of root position noise
    root_rot_jitter: float = 0.02  # rad, std of root rotation noise
    jitter_cutoff_hz: float = 2.5
    skate_speed: float = 0.1  # m/s, std of the horizontal root drift velocity
    skate_cutoff_hz: float = 0.8
    repeat_prob: float = 0.03  # per frame: the frame repeats its predecessor
    drop_prob: float = 0.03  # per frame: one source frame is skipped
    time_warp: float = 0.1  # std of the relative playback-speed wobble
    time_warp_cutoff_hz: float = 0.5
    height_offset: tuple[float, float] = (0.0, 0.04)  # m, uniform: floating feet (sinking: floor_fix)
    lean: float = 0.1  # rad, std of each horizontal component of a constant pelvis tilt
    com_push: float = 0.25  # rad, peak whole-body tip about the ground under the CoM
    com_push_windows: int = 3  # number of tipping episodes, 0.8-1.6 s each
    floor_fix: bool = True  # lift the root where a sole would go below the clean clip's lowest point


def band_limited_noise(
    rng: np.random.Generator, num: int, dims: int, fps: float, cutoff_hz: float
) -> np.ndarray:
    """(num, dims) Gaussian noise without content above cutoff_hz, unit std per column."""
    spec = np.fft.rfft(rng.standard_normal((num, dims)), axis=0)
    spec[np.fft.rfftfreq(num, 1.0 / fps) > cutoff_hz] = 0.0
    noise = np.fft.irfft(spec, n=num, axis=0)
    noise -= noise.mean(axis=0)
    return noise / np.maximum(noise.std(axis=0), 1e-12)


def _resample_at(kin: Kinematics, src: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    idx = np.minimum(np.floor(src).astype(np.int64), kin.num_frames - 2)
    alpha = src - idx
    a = alpha[:, None]
    pos = (1 - a) * kin.root_pos[idx] + a * kin.root_pos[idx + 1]
    joints = (1 - a) * kin.joint_pos[idx] + a * kin.joint_pos[idx + 1]
    return pos, quat_slerp(kin.root_quat[idx], kin.root_quat[idx + 1], alpha), joints


def glitch_times(num: int, fps: float, cfg: LowQualityConfig, rng: np.random.Generator) -> np.ndarray:
    """Fractional source frame of each output frame: warped speed, repeats (0) and drops (2)."""
    speed = 1.0 + cfg.time_warp * band_limited_noise(rng, num, 1, fps, cfg.time_warp_cutoff_hz)[:, 0]
    speed = np.clip(speed, 0.5, 1.5)
    event = rng.random(num)
    speed[event < cfg.repeat_prob] = 0.0
    speed[(event >= cfg.repeat_prob) & (event < cfg.repeat_prob + cfg.drop_prob)] = 2.0
    src = np.concatenate([[0.0], np.cumsum(speed[1:])])
    return np.minimum(src, num - 1)


def lowest_sole_point(root_pos: np.ndarray, root_quat: np.ndarray, joint_pos: np.ndarray) -> np.ndarray:
    """(T,) height of the lowest point of either foot."""
    return forward_kinematics(root_pos, root_quat, joint_pos)[3][..., 2].reshape(root_pos.shape[0], -1).min(1)


def degrade(kin: Kinematics, cfg: LowQualityConfig, rng: np.random.Generator) -> Kinematics:
    """A low-quality copy of ``kin`` with the artefacts of ``cfg``, drawn from ``rng``."""
    num, fps = kin.num_frames, kin.fps
    floor = min(0.0, float(lowest_sole_point(kin.root_pos, kin.root_quat, kin.joint_pos).min()))
    pos, quat, joints = _resample_at(kin, glitch_times(num, fps, cfg, rng))

    lean = np.r_[rng.normal(0.0, cfg.lean, 2), 0.0]
    quat = quat_mul(quat_from_rotvec(lean)[None], quat)

    _, _, com, _ = forward_kinematics(pos, quat, joints)
    t = np.arange(num) / fps
    tilt = np.zeros((num, 3))
    for _ in range(cfg.com_push_windows):
        dur = rng.uniform(0.8, 1.6)
        start = rng.uniform(0.0, max(t[-1] - dur, 0.0))
        heading = rng.uniform(0, 2 * np.pi)
        s = np.clip((t - start) / dur, 0.0, 1.0)
        profile = 64.0 * s**3 * (1 - s) ** 3  # C2 bump, peak 1
        # Tipping about the horizontal axis perpendicular to ``heading`` moves the CoM along it.
        tilt += cfg.com_push * profile[:, None] * np.array([-np.sin(heading), np.cos(heading), 0.0])
    pivot = np.c_[com[:, :2], np.zeros(num)]
    rot = quat_from_rotvec(tilt)
    pos = pivot + quat_rotate(rot, pos - pivot)
    quat = quat_mul(rot, quat)

    pos[:, 2] += rng.uniform(*cfg.height_offset)
    drift_vel = cfg.skate_speed * band_limited_noise(rng, num, 2, fps, cfg.skate_cutoff_hz)
    pos[:, :2] += np.cumsum(drift_vel, axis=0) / fps

    pos += cfg.root_jitter * band_limited_noise(rng, num, 3, fps, cfg.jitter_cutoff_hz)
    rot_noise = cfg.root_rot_jitter * band_limited_noise(rng, num, 3, fps, cfg.jitter_cutoff_hz)
    quat = quat_sign_continuous(quat_normalize(quat_mul(quat_from_rotvec(rot_noise), quat)))
    joints = joints + cfg.joint_jitter * band_limited_noise(
        rng, num, joints.shape[1], fps, cfg.jitter_cutoff_hz
    )
    lo, hi = joint_limits()
    joints = np.clip(joints, lo, hi)
    if cfg.floor_fix:  # no sole below the floor: a reference cannot stand in the ground
        pos[:, 2] += np.maximum(floor - lowest_sole_point(pos, quat, joints), 0.0)

    note = (
        f"lowquality v2: repeat {cfg.repeat_prob:g} / drop {cfg.drop_prob:g} / warp {cfg.time_warp:g}, "
        f"lean {np.degrees(np.linalg.norm(lean)):.1f} deg, "
        f"CoM push {cfg.com_push:g} rad x{cfg.com_push_windows}, height offset, "
        f"skate {cfg.skate_speed:g} m/s, jitter {cfg.joint_jitter:g} rad / {cfg.root_jitter:g} m "
        f"< {cfg.jitter_cutoff_hz:g} Hz" + (", floor fix" if cfg.floor_fix else "")
    )
    return Kinematics(kin.name, pos, quat, joints, fps, [*kin.preprocessing, note])
