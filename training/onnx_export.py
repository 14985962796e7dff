"""Export the actor (observation normaliser + MoE mean, no sampling) to ONNX for deployment.

Input ``obs`` [batch, obs_dim] (float32, dynamic batch), output ``actions`` [batch, num_actions]: the raw
policy output a; the PD target is q* = default_joint_pos + action_scale * a. ``metadata_props`` carry
what a deployment needs: lists as comma-separated numbers/names, the observation layout as JSON.
"""

from __future__ import annotations

import json
import logging
import os
import warnings
from pathlib import Path

import numpy as np
import onnx
import torch
from rsl_rl.models import MLPModel

from fast_warp.training.checkpoint import robot_metadata


def _csv(values) -> str:
    return ",".join(v if isinstance(v, str) else repr(float(v)) for v in values)


def onnx_metadata(
    obs_dim: int, obs_layout: str | dict | list | None = None, extra: dict | None = None
) -> dict:
    """String key/values stored in the model's ``metadata_props``."""
    meta = {k: _csv(v) for k, v in robot_metadata().items()}
    meta["obs_dim"] = str(obs_dim)
    if obs_layout is not None:
        meta["observation_layout"] = obs_layout if isinstance(obs_layout, str) else json.dumps(obs_layout)
    for k, v in (extra or {}).items():
        meta[k] = v if isinstance(v, str) else json.dumps(v)
    return meta


def export_policy_onnx(
    actor: MLPModel,
    path: str | os.PathLike,
    *,
    obs_layout: str | dict | list | None = None,
    extra_metadata: dict | None = None,
    opset: int = 18,
) -> Path:
    """Write ``actor`` (any rsl-rl MLPModel, e.g. MoEModel) to ``path`` with a dynamic batch axis."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    module = actor.as_onnx(verbose=False).to("cpu").eval()
    dummy = torch.zeros(2, actor.obs_dim)  # batch 2 so the exporter cannot specialise on 1
    batch = torch.export.Dim("batch", min=1)
    # The dynamo exporter logs one line per absent optional package (torchvision ops) and warns
    # about a pytree deprecation inside torch itself: neither concerns this graph.
    registry_log = logging.getLogger("torch.onnx._internal.exporter._registration")
    level = registry_log.level
    registry_log.setLevel(logging.ERROR)
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        program = torch.onnx.export(
            module,
            (dummy,),
            input_names=["obs"],
            output_names=["actions"],
            opset_version=opset,
            dynamo=True,
            verbose=False,
            dynamic_shapes=({0: batch},),
            external_data=False,
        )
    registry_log.setLevel(level)
    model = program.model_proto
    for k, v in onnx_metadata(actor.obs_dim, obs_layout, extra_metadata).items():
        model.metadata_props.add(key=k, value=v)
    onnx.checker.check_model(model)
    tmp = path.with_name(f".{path.name}.tmp")
    onnx.save(model, tmp)
    os.replace(tmp, path)  # never a half-written policy file
    return path


def read_metadata(path: str | os.PathLike) -> dict[str, str]:
    """The key/value metadata of an exported ONNX file (without loading external weights)."""
    return {p.key: p.value for p in onnx.load(str(path), load_external_data=False).metadata_props}


def max_abs_error(path: str | os.PathLike, actor: MLPModel, obs: torch.Tensor) -> float:
    """Largest |onnxruntime - torch| over a batch of concatenated actor observations."""
    import onnxruntime as ort

    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    x = obs.detach().cpu().float()
    (got,) = sess.run(["actions"], {"obs": x.numpy()})
    with torch.no_grad():
        ref = actor.as_onnx(verbose=False).to("cpu").eval()(x).numpy()
    return float(np.abs(got - ref).max())
