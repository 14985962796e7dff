"""Named evaluation protocols: which failures end an evaluation episode (FAST appendix "Task Failure").

- ``train``: the training terminations (fast-adaptation experiments): root height deviation > 0.25 m,
  anchor projected-gravity z difference > 0.8, any end-effector (ankles, wrists) height deviation > 0.25 m.
- ``base_comparison``: root height 0.25 m, end-effector heights 0.25 m, **root position deviation
  > 2.0 m** (3-D, world), no orientation check.
- ``com_ablation``: root height 0.25 m, end-effector heights relaxed to 0.5 m, root position > 1.5 m,
  no orientation check.

All map onto ``fast_warp.kernels.terminations.TerminationConfig.from_protocol`` (the env's kernel);
``failure_bits`` is the same test in float64 NumPy for the single-world CPU rollouts of external
policies. End-effector targets: the env compares against the anchor-relative reference, whose
heights equal the global reference heights (the re-rooting is yaw + horizontal only), so the
NumPy test compares world heights directly.
"""

from __future__ import annotations

import numpy as np

from fast_warp import robot
from fast_warp.kernels.terminations import PROTOCOLS, REASON_BITS, TerminationConfig

__all__ = ["PROTOCOLS", "REASON_BITS", "protocol_config", "failure_bits", "describe"]

_ROOT = robot.body_index(robot.ROOT_BODY)
_ANCHOR = robot.body_index(robot.ANCHOR_BODY)
_EE = robot.body_indices(robot.END_EFFECTOR_BODIES)


def protocol_config(name: str) -> TerminationConfig:
    """The termination thresholds of protocol ``name`` (raises ValueError for an unknown name)."""
    return TerminationConfig.from_protocol(name)


def _gravity_z(quat_wxyz: np.ndarray) -> float:
    """The z component of world gravity (0, 0, −1) in the frame of ``quat_wxyz``: −R[2, 2]."""
    w, x, y, z = quat_wxyz / np.linalg.norm(quat_wxyz)
    return -(1.0 - 2.0 * (x * x + y * y))


def failure_bits(
    cfg: TerminationConfig,
    body_pos: np.ndarray,
    body_quat: np.ndarray,
    ref_body_pos: np.ndarray,
    ref_body_quat: np.ndarray,
    state_finite: bool = True,
) -> int:
    """Bitmask (``REASON_BITS``) of the failed checks for one world; 0 = still tracking.

    ``body_pos``/``ref_body_pos`` (30, 3) m and ``body_quat``/``ref_body_quat`` (30, 4) wxyz, in
    ``robot.BODY_NAMES`` order, world frame.
    """
    if not state_finite:
        return REASON_BITS["nonfinite"]
    bits = 0
    d_root = body_pos[_ROOT] - ref_body_pos[_ROOT]
    if cfg.root_height is not None and abs(d_root[2]) > cfg.root_height:
        bits |= REASON_BITS["root_height"]
    if cfg.anchor_gravity is not None:
        err = abs(_gravity_z(ref_body_quat[_ANCHOR]) - _gravity_z(body_quat[_ANCHOR]))
        if err > cfg.anchor_gravity:
            bits |= REASON_BITS["anchor_gravity"]
    if cfg.ee_height is not None:
        if np.max(np.abs(body_pos[_EE, 2] - ref_body_pos[_EE, 2])) > cfg.ee_height:
            bits |= REASON_BITS["ee_height"]
    if cfg.root_pos is not None and np.linalg.norm(d_root) > cfg.root_pos:
        bits |= REASON_BITS["root_pos"]
    return bits


def describe(name: str) -> str:
    """One line naming the active checks of a protocol, for reports."""
    c = protocol_config(name)
    parts = [f"root height > {c.root_height} m"] if c.root_height is not None else []
    if c.anchor_gravity is not None:
        parts.append(f"anchor gravity-z error > {c.anchor_gravity}")
    if c.ee_height is not None:
        parts.append(f"end-effector height > {c.ee_height} m")
    if c.root_pos is not None:
        parts.append(f"root position > {c.root_pos} m")
    return f"{name}: fail if " + ", ".join(parts)
