"""Sim2sim conditions of a plain CPU MuJoCo rollout: physics rate, observation noise, action delay,
PD-gain scale and friction (the rows of the sim2sim gap table, docs/deploy.md).

- ``physics_hz``: 200 (the training scene's 5 ms step) or 1000 (1 ms); the policy runs at 50 Hz either way.
- ``obs_noise``: multiple of the training actor noise (``ObsNoiseConfig``, U[−a, a] per column),
  applied by our ONNX policy to its observation row; 0 = noise-free.
- ``action_delay_ms``: 0–20 ms between the policy's output and the PD target changing (the previous
  target is held for that many physics steps of the 20 ms control period); a multiple of the step.
- ``gain_scale``: kp and kd × 0.9–1.1 (an actuator model error of up to ±10 %).
- ``friction``: foot–floor sliding friction 0.4–1.2 (None: the scene's; the feet's contact priority
  makes their value the one used, so both the feet and the floor are set).
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass
from typing import TYPE_CHECKING

import mujoco

from fast_warp.sim.scene import FLOOR_NAME, FOOT_GEOM_RE, build_model

if TYPE_CHECKING:
    from fast_warp.eval.cpu_rollout import CpuWorld
    from fast_warp.eval.external import PDGains

PHYSICS_HZ = (200, 1000)
CONTROL_HZ = 50
MAX_DELAY_MS = 20.0
GAIN_SCALE_RANGE = (0.9, 1.1)
FRICTION_RANGE = (0.4, 1.2)


@dataclass(frozen=True)
class Conditions:
    """Sim-to-sim test conditions of a CPU MuJoCo rollout: physics rate (Hz), observation-noise
    scale, action delay (ms, a multiple of the physics step), PD gain scale and floor friction (None:
    the model's). Validated on construction (ValueError).
    """

    physics_hz: int = 200
    obs_noise: float = 0.0
    action_delay_ms: float = 0.0
    gain_scale: float = 1.0
    friction: float | None = None
    seed: int = 0  # observation-noise stream

    def __post_init__(self) -> None:
        if self.physics_hz not in PHYSICS_HZ:
            raise ValueError(f"physics_hz {self.physics_hz}: must be one of {PHYSICS_HZ}")
        if not (math.isfinite(self.obs_noise) and self.obs_noise >= 0):
            raise ValueError(f"obs_noise {self.obs_noise}: must be a finite number >= 0")
        step_ms = 1000.0 / self.physics_hz
        if not 0 <= self.action_delay_ms <= MAX_DELAY_MS:
            raise ValueError(f"action_delay_ms {self.action_delay_ms}: must lie in [0, {MAX_DELAY_MS:g}]")
        if abs(self.action_delay_ms / step_ms - round(self.action_delay_ms / step_ms)) > 1e-9:
            raise ValueError(
                f"action_delay_ms {self.action_delay_ms}: must be a multiple of the {step_ms:g} ms physics "
                f"step at {self.physics_hz} Hz"
            )
        lo, hi = GAIN_SCALE_RANGE
        if not lo <= self.gain_scale <= hi:
            raise ValueError(f"gain_scale {self.gain_scale}: must lie in [{lo}, {hi}] (PD gains ±10 %)")
        lo, hi = FRICTION_RANGE
        if self.friction is not None and not lo <= self.friction <= hi:
            raise ValueError(f"friction {self.friction}: must lie in [{lo}, {hi}]")

    @property
    def substeps(self) -> int:
        """Physics steps per 50 Hz control step."""
        return self.physics_hz // CONTROL_HZ

    @property
    def delay_substeps(self) -> int:
        """Physics steps during which the previous PD target stays applied (the action delay)."""
        return round(self.action_delay_ms * self.physics_hz / 1000.0)

    def label(self) -> str:
        """Short row label: the physics rate plus every condition that differs from the default."""
        base = Conditions(self.physics_hz)
        parts = [f"{self.physics_hz} Hz"]
        for f in ("obs_noise", "action_delay_ms", "gain_scale", "friction"):
            v = getattr(self, f)
            if v != getattr(base, f):
                parts.append({"obs_noise": f"noise ×{v:g}", "action_delay_ms": f"delay {v:g} ms",
                              "gain_scale": f"gains ×{v:g}", "friction": f"friction {v:g}"}[f])  # fmt: skip
        return ", ".join(parts)

    def model(self) -> mujoco.MjModel:
        """The training scene at ``physics_hz`` with ``friction`` on the feet and the floor."""
        m = build_model()
        m.opt.timestep = 1.0 / self.physics_hz
        if self.friction is not None:
            for g in range(m.ngeom):
                name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or ""
                if name == FLOOR_NAME or re.match(FOOT_GEOM_RE, name):
                    m.geom_friction[g, 0] = self.friction
        return m

    def world(self, gains: PDGains | None, model: mujoco.MjModel | None = None) -> CpuWorld:
        """A CPU world under these conditions (``model``: one already built by ``model()``)."""
        from fast_warp.eval.cpu_rollout import CpuWorld

        if gains is not None and self.gain_scale != 1.0:
            gains = dataclasses.replace(gains, kp=gains.kp * self.gain_scale, kd=gains.kd * self.gain_scale)
        return CpuWorld(gains, model or self.model(), self.substeps, self.delay_substeps)
