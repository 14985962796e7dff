"""The tracking environment (an rsl-rl VecEnv) and its configuration."""

from fast_warp.env.config import EnvConfig
from fast_warp.env.tracking import TrackingEnv

__all__ = ["EnvConfig", "TrackingEnv"]
