"""Robot assets shipped with fast_warp (installed as ``fast_warp.assets``)."""

from pathlib import Path

ASSETS_DIR = Path(__file__).resolve().parent
G1_XML = ASSETS_DIR / "unitree_g1" / "g1.xml"
