"""fast_warp: FAST humanoid whole-body control on MuJoCo-Warp."""

__version__ = "0.1.0"
