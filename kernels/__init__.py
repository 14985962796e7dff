"""Warp kernels of the tracking task (installed as ``fast_warp.kernels``)."""
