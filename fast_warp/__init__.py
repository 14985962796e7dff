"""fast_warp: FAST humanoid whole-body control on MuJoCo-Warp."""

import os
import sys
from pathlib import Path

__version__ = "0.1.0"

# The top-level folders kernels/, training/ and assets/ install as fast_warp.kernels,
# fast_warp.training and fast_warp.assets (setuptools package-dir). When the package runs from a
# checkout, map that checkout's own folders: an editable install of another checkout would otherwise
# supply its kernels/ and training/ through its meta-path finder (which comes after the PathFinder
# that reads __path__). The checkout is recognised by its pyproject.toml, so a foreign top-level
# ``kernels`` package next to an installed fast_warp (site-packages) is never picked up.
_ROOT = Path(__file__).resolve().parent.parent


def _is_checkout(root: Path) -> bool:
    try:
        marker = (root / "pyproject.toml").read_text(errors="replace")
    except OSError:
        return False
    return 'name = "fast-warp"' in marker and (root / "kernels" / "__init__.py").is_file()


if _is_checkout(_ROOT):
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
