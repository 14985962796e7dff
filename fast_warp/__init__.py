"""fast_warp: FAST humanoid whole-body control on MuJoCo-Warp."""

import importlib.util
import os
import sys
from pathlib import Path

__version__ = "0.1.0"

# The top-level folders kernels/, training/ and assets/ install as fast_warp.kernels,
# fast_warp.training and fast_warp.assets (setuptools package-dir). When the package runs
# straight from a checkout (PYTHONPATH=repo, e.g. on the GPU machine), map them the same way.
_ROOT = Path(__file__).resolve().parent.parent
if importlib.util.find_spec("fast_warp.kernels") is None and (_ROOT / "kernels" / "__init__.py").exists():
    __path__.append(str(_ROOT))  # noqa: F821  (package __path__)


# Offscreen rendering (videos): MuJoCo reads MUJOCO_GL when it first makes a GL context, and some
# backends only work if chosen before mujoco is imported. EGL where an NVIDIA driver is present,
# else OSMesa (apt-get install libosmesa6). An explicit MUJOCO_GL always wins.
def _offscreen_gl() -> str | None:
    if Path("/proc/driver/nvidia/version").exists():
        return "egl"
    import ctypes.util

    return "osmesa" if ctypes.util.find_library("OSMesa") else None


if "MUJOCO_GL" not in os.environ and "mujoco" not in sys.modules and (_gl := _offscreen_gl()):
    os.environ["MUJOCO_GL"] = _gl
