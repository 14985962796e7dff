"""Scene construction and the batched MuJoCo-Warp simulator."""

from fast_warp.sim.backend import BACKENDS, SimBackend, make_sim
from fast_warp.sim.batched import BatchedSim, SimConfig
from fast_warp.sim.scene import SceneConfig, build_model, build_spec

__all__ = [
    "BACKENDS",
    "SimBackend",
    "make_sim",
    "BatchedSim",
    "SceneConfig",
    "SimConfig",
    "build_model",
    "build_spec",
]
