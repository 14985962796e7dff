"""A checkpoint's actor to ONNX (``python -m fast_warp.export onnx CKPT --out policy.onnx``).

The file carries what a deployment needs in its metadata (training/onnx_export.py): the robot's joint
order, gains, default pose and action scale, the actor observation layout (JSON) and its name
(``actor_obs``: "full" or "robot", kernels.observations.ACTOR_LAYOUTS; ``com_obs``: "false" for
the w.o. CoM ablation, whose layout has no CoM/CoP terms).
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
from tensordict import TensorDict

from fast_warp import robot
from fast_warp.kernels.observations import ACTOR_LAYOUTS, layout_to_json, match_actor_layout


def actor_layout_of(layout_json: str) -> tuple[str, bool] | None:
    """(ACTOR_LAYOUTS name, with CoM terms) of the layout a layout JSON lists, None if none matches."""
    return match_actor_layout([(t["name"], t["size"]) for t in json.loads(layout_json)["terms"]])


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
    found = actor_layout_of(layout)
    if found is None:
        raise ValueError(f"{checkpoint}: its actor layout matches none of {list(ACTOR_LAYOUTS)}")
    name, com_obs = found
    dim = json.loads(layout)["dim"]
    obs = TensorDict({"policy": torch.zeros(2, dim), "critic": torch.zeros(2, 1)}, [2])
    actor = checkpoint_actor(checkpoint, obs, robot.NUM_JOINTS, torch.device("cpu"))
    meta = {"checkpoint": checkpoint.name, "actor_obs": name, "com_obs": str(com_obs).lower()}
    return export_policy_onnx(actor, out, obs_layout=layout, extra_metadata=meta)
