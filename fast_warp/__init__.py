"""fast_warp: FAST humanoid whole-body control on MuJoCo-Warp."""

import importlib.util
from pathlib import Path

__version__ = "0.1.0"

# The top-level folders kernels/, training/ and assets/ install as fast_warp.kernels,
# fast_warp.training and fast_warp.assets (setuptools package-dir). When the package runs
# straight from a checkout (PYTHONPATH=repo, e.g. on the GPU machine), map them the same way.
_ROOT = Path(__file__).resolve().parent.parent
if importlib.util.find_spec("fast_warp.kernels") is None and (_ROOT / "kernels" / "__init__.py").exists():
    __path__.append(str(_ROOT))  # noqa: F821  (package __path__)
