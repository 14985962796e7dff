"""PyTorch models, PPO and adaptation (installed as ``fast_warp.training``)."""
