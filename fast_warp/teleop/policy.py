"""The exported actor (training/onnx_export.py) under onnxruntime, with the deployment metadata it carries."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from fast_warp import robot
from fast_warp.kernels.observations import ACTOR_LAYOUT, layout_dim


def _floats(meta: dict[str, str], key: str, default: np.ndarray) -> np.ndarray:
    return np.array(meta[key].split(","), dtype=np.float64) if key in meta else default.copy()


class OnnxPolicy:
    """``act(obs) -> a`` (raw action); PD target = default_joint_pos + action_scale · a."""

    def __init__(self, path: str | os.PathLike, threads: int = 1):
        import onnxruntime as ort

        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads  # one core: the loop is latency-bound, not throughput-bound
        opts.inter_op_num_threads = 1
        self.path = Path(path)
        self.session = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
        meta = self.session.get_modelmeta().custom_metadata_map
        inp = self.session.get_inputs()[0]
        self.input_name, self.obs_dim = inp.name, int(inp.shape[-1])
        if self.obs_dim != layout_dim(ACTOR_LAYOUT):
            raise ValueError(
                f"{path}: input width {self.obs_dim}, ACTOR_LAYOUT has {layout_dim(ACTOR_LAYOUT)}"
            )
        if "joint_names" in meta and tuple(meta["joint_names"].split(",")) != robot.JOINT_NAMES:
            raise ValueError(f"{path}: joint order differs from fast_warp.robot.JOINT_NAMES")
        if "observation_layout" in meta:
            terms = [(t["name"], t["size"]) for t in json.loads(meta["observation_layout"])["terms"]]
            if terms != [(t.name, t.size) for t in ACTOR_LAYOUT]:
                raise ValueError(f"{path}: observation layout differs from ACTOR_LAYOUT")
        self.default_joint_pos = _floats(meta, "default_joint_pos", robot.DEFAULT_JOINT_POS)
        self.action_scale = _floats(meta, "action_scale", robot.ACTION_SCALE)
        self.stiffness = _floats(meta, "stiffness", robot.STIFFNESS)
        self.damping = _floats(meta, "damping", robot.DAMPING)
        self._x = np.zeros((1, self.obs_dim), np.float32)

    def act(self, obs: np.ndarray) -> np.ndarray:
        self._x[0] = obs
        (a,) = self.session.run(None, {self.input_name: self._x})
        return a[0]

    def target(self, action: np.ndarray) -> np.ndarray:
        return self.default_joint_pos + self.action_scale * action


def fresh_actor(small: bool = True, seed: int = 0):
    """An untrained FAST actor (MoE; ``small``: 4 experts of 64-32-16, else the paper's 12 of 512-256-128)."""
    os.environ.setdefault("GIT_PYTHON_REFRESH", "quiet")
    import torch
    from tensordict import TensorDict

    from fast_warp.training.config import OBS_GROUPS
    from fast_warp.training.distribution import CLASS_NAME as DISTRIBUTION_CLASS
    from fast_warp.training.moe import MoEModel

    torch.manual_seed(seed)
    dim = layout_dim(ACTOR_LAYOUT)
    obs = TensorDict({"policy": torch.zeros(2, dim)}, [2])
    hidden, experts = ((64, 32, 16), 4) if small else ((512, 256, 128), 12)
    gauss = {"class_name": DISTRIBUTION_CLASS, "init_std": 1.0}
    return MoEModel(obs, OBS_GROUPS, "actor", robot.NUM_JOINTS, hidden_dims=hidden,
                    num_experts=experts, distribution_cfg=gauss)  # fmt: skip


def export_fresh_policy(path: str | os.PathLike, small: bool = True, seed: int = 0):
    """Export ``fresh_actor`` with the real metadata (plumbing tests, benchmarks); returns (actor, path)."""
    from fast_warp.kernels.observations import layout_to_json
    from fast_warp.training.onnx_export import export_policy_onnx

    actor = fresh_actor(small, seed)
    return actor, export_policy_onnx(actor, path, obs_layout=layout_to_json(ACTOR_LAYOUT))
