"""The simulated G1 the tracker drives: one CPU MuJoCo world of the training scene (200 Hz, 4 substeps).

CPU MuJoCo rather than a one-world MuJoCo-Warp env: on a CPU-only host Warp's CPU backend runs
mujoco-warp's solver as many serial kernel launches per substep (and JIT-compiles its modules on
first use), while native MuJoCo steps the G1 in ~0.1 ms per substep. The observation is rebuilt in
NumPy to ACTOR_LAYOUT exactly (teleop/observation.py, tested against the Warp kernel).
"""

from __future__ import annotations

import mujoco
import numpy as np

from fast_warp import robot
from fast_warp.eval.external import PDGains, apply_gains
from fast_warp.sim.scene import build_model


class TeleopWorld:
    def __init__(
        self, stiffness: np.ndarray | None = None, damping: np.ndarray | None = None, substeps: int = 4
    ):
        self.model = build_model()
        if stiffness is not None and damping is not None:  # the policy's gains (export metadata)
            apply_gains(self.model, PDGains(stiffness, damping, robot.EFFORT_LIMIT, robot.DEFAULT_JOINT_POS))
        self.data = mujoco.MjData(self.model)
        self.substeps = substeps
        self.dt = substeps * self.model.opt.timestep
        self.reset()

    def reset(self, x: float = 0.0, y: float = 0.0, yaw: float = 0.0) -> None:
        """Default standing keyframe at (x, y) facing ``yaw``."""
        m, d = self.model, self.data
        mujoco.mj_resetDataKeyframe(m, d, 0)
        d.qpos[0:2] = x, y
        d.qpos[3:7] = np.cos(0.5 * yaw), 0.0, 0.0, np.sin(0.5 * yaw)
        mujoco.mj_forward(m, d)

    def step(self, target: np.ndarray) -> None:
        self.data.ctrl[:] = target
        for _ in range(self.substeps):
            mujoco.mj_step(self.model, self.data)
        mujoco.mj_kinematics(self.model, self.data)  # bodies consistent with the integrated qpos

    def fallen(self, min_height: float) -> bool:
        d = self.data
        return not (np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()) or d.qpos[2] < min_height
