"""Benchmarks (``python -m fast_warp.bench``): physics, task kernels vs their PyTorch twin, env steps."""
