"""Scene construction and the batched MuJoCo-Warp simulator.

Names resolve on first use (PEP 562): importing ``fast_warp.sim.config`` for a CLI's ``--help`` must
not pull in mujoco-warp and torch."""

import importlib

_HOME = {
    "BACKENDS": "backend",
    "SimBackend": "backend",
    "make_sim": "backend",
    "BatchedSim": "batched",
    "SimConfig": "config",
    "SceneConfig": "scene",
    "build_model": "scene",
    "build_spec": "scene",
}
__all__ = list(_HOME)


def __getattr__(name: str):
    if name not in _HOME:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{_HOME[name]}"), name)
