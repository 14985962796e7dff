"""PyTorch models, PPO and adaptation (installed as ``fast_warp.training``)."""

import os

# rsl_rl.utils.logger imports GitPython at import time, which fails hard when no git binary exists.
os.environ.setdefault("GIT_PYTHON_REFRESH", "quiet")
