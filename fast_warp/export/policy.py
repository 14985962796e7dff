"""A checkpoint's actor to ONNX (``python -m fast_warp.export onnx CKPT --out policy.onnx``).

The file carries what a deployment needs in its metadata (training/onnx_export.py): the robot's joint
order, gains, default pose and action scale, the actor observation layout (JSON) and its name
(``actor_obs``: "full" or "robot", kernels.observations.ACTOR_LAYOUTS).
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
from tensordict import TensorDict

from fast_warp import robot
from fast_warp.kernels.observations import ACTOR_LAYOUTS, layout_to_json


def layout_name(layout_json: str) -> str | None:
    """The ACTOR_LAYOUTS name whose terms (name, size) a layout JSON lists, None if none matches."""
    terms = [(t["name"], t["size"]) for t in json.loads(layout_json)["terms"]]
    for name, layout in ACTOR_LAYOUTS.items():
        if terms == [(t.name, t.size) for t in layout]:
            return name
    return None


def export_checkpoint_onnx(checkpoint: str | Path, out: str | Path) -> Path:
    """Rebuild the actor of ``checkpoint`` and write it (normaliser + MoE mean) with its metadata."""
    from fast_warp.eval.policies import checkpoint_actor
    from fast_warp.training.checkpoint import load_checkpoint
    from fast_warp.training.onnx_export import export_policy_onnx

    checkpoint = Path(checkpoint)
    if not checkpoint.is_file():
        raise FileNotFoundError(f"{checkpoint}: no such checkpoint")
    data = load_checkpoint(checkpoint)
    layouts = data.get("obs_layouts") or {}
    env = (data.get("config") or {}).get("env") or {}
    if "policy" in layouts:
        layout = layouts["policy"]
    else:  # older checkpoints: the layout their env config names
        layout = layout_to_json(ACTOR_LAYOUTS[env.get("actor_obs", "full")])
    name = layout_name(layout)
    if name is None:
        raise ValueError(f"{checkpoint}: its actor layout matches none of {list(ACTOR_LAYOUTS)}")
    dim = json.loads(layout)["dim"]
    obs = TensorDict({"policy": torch.zeros(2, dim), "critic": torch.zeros(2, 1)}, [2])
    actor = checkpoint_actor(checkpoint, obs, robot.NUM_JOINTS, torch.device("cpu"))
    meta = {"checkpoint": checkpoint.name, "actor_obs": name}
    return export_policy_onnx(actor, out, obs_layout=layout, extra_metadata=meta)
