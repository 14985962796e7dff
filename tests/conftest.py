"""Test-session setup shared by every test folder."""

import os

# Offscreen rendering backend for the video tests; must be set before anything imports mujoco.
os.environ.setdefault("MUJOCO_GL", "egl" if os.path.exists("/proc/driver/nvidia/version") else "osmesa")
os.environ.setdefault("GIT_PYTHON_REFRESH", "quiet")  # rsl-rl imports GitPython at import time
