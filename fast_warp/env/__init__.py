"""The tracking environment (an rsl-rl VecEnv) and its configuration.

``TrackingEnv`` resolves on first use (PEP 562), so ``EnvConfig`` (a CLI's ``--help``) does not import
rsl-rl, tensordict and mujoco-warp."""

import importlib

_HOME = {"EnvConfig": "config", "TrackingEnv": "tracking"}
__all__ = list(_HOME)


def __getattr__(name: str):
    if name not in _HOME:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{_HOME[name]}"), name)
