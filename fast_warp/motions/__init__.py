"""Motion data: the 50 fps motion file, annotation (FK, velocities, CoM, CoP, contacts),
converters from LAFAN1-G1 CSV / TWIST2-GMT pickles / mjlab npz / JSON, and the device library.

Submodules import lazily where heavy (``library`` pulls in Warp).
"""

from fast_warp.motions.annotate import ContactConfig, annotate, forward_kinematics
from fast_warp.motions.format import SCHEMA_VERSION, Motion, MotionFormatError, load_motion

__all__ = [
    "SCHEMA_VERSION",
    "ContactConfig",
    "Motion",
    "MotionFormatError",
    "annotate",
    "forward_kinematics",
    "load_motion",
]
