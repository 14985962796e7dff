"""Simulation settings (a dataclass; every field is a CLI flag). No Warp or torch import, so
``--help`` and config parsing stay fast; ``fast_warp.sim.batched`` re-exports it."""

from __future__ import annotations

from dataclasses import dataclass, field

from fast_warp.sim.scene import SceneConfig


@dataclass
class SimConfig:
    num_worlds: int = 16
    device: str | None = None  # None: CUDA when available, else Warp's CPU device
    substeps: int = 4  # physics steps per policy step (0.005 s · 4 = 50 Hz)
    nconmax: int = 48  # contacts per world; a G1 on flat ground peaks near 30 (fast_warp.bench contacts)
    njmax: int = 256  # constraint rows per world (pyramidal cones: 4 rows per condim-3 contact)
    use_graph: bool = True  # capture the substep loop as a CUDA graph
    per_world_model: bool = True  # give RANDOMISED_MODEL_FIELDS a world dimension
    # MuJoCo-Warp's run-to-run deterministic mode (contacts sorted, constraint rows in a fixed order,
    # order-invariant atomic sums). Measured on an H100: 35x slower per evaluation step and still not
    # repeatable (docs/evaluation.md). On the CPU the step is deterministic either way.
    deterministic: bool = False
    scene: SceneConfig = field(default_factory=SceneConfig)

    def __post_init__(self) -> None:
        bad = [f"sim.{k} {getattr(self, k)!r} must be >= 1" for k in ("substeps", "nconmax", "njmax")
               if not (isinstance(getattr(self, k), int) and getattr(self, k) >= 1)]  # fmt: skip
        if bad:
            raise ValueError("; ".join(bad))
