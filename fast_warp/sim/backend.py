"""What the env and the task kernels need from a physics backend, and a factory to pick one.

Every backend exposes mujoco-warp ``Model``/``Data`` (``model``, ``data``) in MuJoCo layout
(world body first, wxyz quaternions) so the kernels in ``fast_warp.kernels`` run unchanged, plus
zero-copy torch views of the same memory. See docs/backends.md.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import mujoco
import numpy as np
import torch
import warp as wp

from fast_warp.sim.batched import SimConfig

BACKENDS: tuple[str, ...] = ("mujoco_warp", "newton")


@runtime_checkable
class SimBackend(Protocol):
    """N G1 worlds; one ``step()`` = one 50 Hz policy step. Views alias ``data``/``model`` memory."""

    cfg: SimConfig
    device: wp.context.Device
    torch_device: torch.device
    num_worlds: int
    dt: float  # policy step, s
    mjm: mujoco.MjModel  # host model whose names and index layout match ``model``
    model: Any  # mujoco_warp.Model, per-world copies of the randomised fields
    data: Any  # mujoco_warp.Data, nworld = num_worlds

    # (nworld, ·) torch views of ``data``: write in place.
    qpos: torch.Tensor
    qvel: torch.Tensor
    ctrl: torch.Tensor  # PD position targets, rad
    xpos: torch.Tensor  # (nworld, 31, 3)
    xquat: torch.Tensor  # (nworld, 31, 4), wxyz
    xipos: torch.Tensor
    cvel: torch.Tensor
    subtree_com: torch.Tensor
    nacon: torch.Tensor
    # Per-world randomisable model fields (views of ``model``).
    geom_friction: torch.Tensor
    geom_solref: torch.Tensor
    body_ipos: torch.Tensor
    body_mass: torch.Tensor

    @property
    def joint_pos(self) -> torch.Tensor: ...
    @property
    def joint_vel(self) -> torch.Tensor: ...
    def step(self) -> None: ...
    def forward(self) -> None: ...
    def reset_to_default(self) -> None: ...
    def reset_worlds(self, mask: torch.Tensor, qpos: torch.Tensor, qvel: torch.Tensor) -> None: ...
    def set_const(self) -> None: ...
    def default_qpos(self) -> np.ndarray: ...
    def finite_mask(self) -> torch.Tensor: ...


def make_sim(cfg: SimConfig | None = None, backend: str = "mujoco_warp") -> SimBackend:
    """Build the simulator named by ``backend`` (one of ``BACKENDS``)."""
    if backend == "mujoco_warp":
        from fast_warp.sim.batched import BatchedSim

        return BatchedSim(cfg)
    if backend == "newton":
        from fast_warp.sim.newton_sim import NewtonSim  # imports newton: only when asked for

        return NewtonSim(cfg)
    raise ValueError(f"unknown sim backend {backend!r}; choose one of {', '.join(BACKENDS)}")
