"""N G1 worlds on MuJoCo-Warp: one call = one 50 Hz policy step, zero-copy torch views.

On CUDA the substep loop is captured once as a CUDA graph (Warp's mempool on; mujoco-warp's
arrays are allocated before capture and only updated in place after), so a policy step is a
single graph launch. On the CPU the same kernels run eagerly (tests, CI).
"""

from __future__ import annotations

import os
from collections.abc import Callable

import mujoco
import mujoco_warp as mjw
import numpy as np
import torch
import warp as wp

from fast_warp import robot
from fast_warp.first_run import init_warp
from fast_warp.sim.config import SimConfig  # noqa: F401 (re-exported)
from fast_warp.sim.scene import build_model

# Warp prints one line per compiled module (hundreds for mujoco-warp): keep progress bars readable.
# Set FAST_WARP_WARP_VERBOSE=1 to see them.
if not os.environ.get("FAST_WARP_WARP_VERBOSE"):
    wp.config.log_level = wp.LOG_WARNING

# Model fields that get a per-world copy so domain randomisation can write them.
RANDOMISED_MODEL_FIELDS = ("geom_friction", "geom_solref", "body_ipos", "body_invweight0", "dof_invweight0")


def default_device() -> str:
    init_warp()  # the first Warp call of most CLIs: start Warp without the no-GPU warning
    return "cuda:0" if wp.is_cuda_available() else "cpu"


class BatchedSim:
    """Batched G1 simulation. Torch views (``self.qpos`` …) alias Warp memory: write in place."""

    def __init__(self, cfg: SimConfig | None = None):
        self.cfg = cfg = cfg or SimConfig()
        if cfg.num_worlds < 1:
            raise ValueError(f"num_worlds must be >= 1, got {cfg.num_worlds}")
        self.device = wp.get_device(cfg.device or default_device())
        self.torch_device = torch.device(
            str(self.device).replace("cuda", "cuda") if self.device.is_cuda else "cpu"
        )
        self.mjm: mujoco.MjModel = build_model(cfg.scene)
        self.num_worlds = cfg.num_worlds
        self.dt = cfg.scene.timestep * cfg.substeps
        batch = {f: cfg.num_worlds for f in RANDOMISED_MODEL_FIELDS} if cfg.per_world_model else None
        with wp.ScopedDevice(self.device):
            if self.device.is_cuda:
                wp.set_mempool_enabled(self.device, True)
            try:
                self.model = mjw.put_model(self.mjm, batch_sizes=batch)
                # 10 Newton / 20 line-search iterations is the tracking task's budget by design
                # (BeyondMimic/mjlab): hitting it is expected, not an overflow worth a print per step.
                self.model.opt.warn_overflow &= ~(
                    int(mjw.OverflowType.ITERATIONS) | int(mjw.OverflowType.LS_ITERATIONS)
                )
                self.model.opt.deterministic = int(mjw.DeterminismType.ALL if cfg.deterministic else 0)
                self.data = mjw.make_data(
                    self.mjm, nworld=cfg.num_worlds, nconmax=cfg.nconmax, njmax=cfg.njmax
                )
            except (RuntimeError, MemoryError) as e:
                if "alloc" not in str(e).lower() and not isinstance(e, MemoryError):
                    raise
                raise MemoryError(
                    f"{cfg.num_worlds} worlds (nconmax {cfg.nconmax}, njmax {cfg.njmax} per world) do not "
                    f"fit in the memory of {self.device}: lower --env.num_worlds ({e})"
                ) from e
        self._bind_views()
        self._graph = None
        # Called with k before physics substep k (kernel launches only: captured into any graph of the
        # step). Set it before the first step(): a recorded graph keeps the launches it saw then.
        self.before_substep: Callable[[int], None] | None = None
        self.reset_to_default()

    # ----------------------------------------------------------------------------- views
    def _bind_views(self) -> None:
        d, m = self.data, self.model
        t = wp.to_torch
        self.qpos, self.qvel, self.ctrl = t(d.qpos), t(d.qvel), t(d.ctrl)
        self.xpos, self.xquat, self.xipos = t(d.xpos), t(d.xquat), t(d.xipos)  # xquat: wxyz
        self.cvel, self.subtree_com = t(d.cvel), t(d.subtree_com)
        self.nacon = t(d.nacon)
        self.geom_friction, self.geom_solref, self.body_ipos = (
            t(m.geom_friction),
            t(m.geom_solref),
            t(m.body_ipos),
        )
        self.body_mass = t(m.body_mass)

    @property
    def joint_pos(self) -> torch.Tensor:
        return self.qpos[:, 7:]

    @property
    def joint_vel(self) -> torch.Tensor:
        return self.qvel[:, 6:]

    # ------------------------------------------------------------------------- stepping
    def _substeps(self) -> None:
        for k in range(self.cfg.substeps):
            if self.before_substep is not None:
                self.before_substep(k)
            mjw.step(self.model, self.data)

    def step(self, graph: bool = True) -> None:
        """Advance one policy step (``substeps`` physics steps) with the current ``ctrl`` (which
        ``before_substep``, when set, may rewrite before each substep: the action delay).

        ``graph=False`` launches the substeps' kernels directly, never this sim's own CUDA graph:
        for a caller that captures a larger graph around the call (``TrackingEnv`` captures the
        whole env step; a nested capture is not allowed).
        """
        with wp.ScopedDevice(self.device):
            if not (graph and self.device.is_cuda and self.cfg.use_graph):
                self._substeps()
                return
            if self._graph is None:
                # The first call runs the step eagerly (compiles kernels, lets mujoco-warp allocate),
                # then records the graph; recording executes nothing, so this call is one step.
                self._substeps()
                with wp.ScopedCapture() as capture:
                    self._substeps()
                self._graph = capture.graph
                return
            wp.capture_launch(self._graph)

    def forward(self) -> None:
        """Recompute kinematics, contacts and derived quantities for the current state."""
        with wp.ScopedDevice(self.device):
            mjw.forward(self.model, self.data)

    # --------------------------------------------------------------------------- resets
    def reset_to_default(self) -> None:
        q0 = self.default_qpos()
        self.qpos[:] = torch.as_tensor(q0, dtype=self.qpos.dtype, device=self.qpos.device)
        self.qvel.zero_()
        self.ctrl[:] = torch.as_tensor(
            robot.DEFAULT_JOINT_POS, dtype=self.ctrl.dtype, device=self.ctrl.device
        )
        self.forward()

    def default_qpos(self) -> np.ndarray:
        q = np.zeros(self.mjm.nq)
        q[2], q[3] = robot.DEFAULT_ROOT_HEIGHT, 1.0
        q[7:] = robot.DEFAULT_JOINT_POS
        return q

    def reset_worlds(self, mask: torch.Tensor, qpos: torch.Tensor, qvel: torch.Tensor) -> None:
        """Set state of worlds where ``mask`` is true (others untouched), then run forward kinematics.

        ``qpos``/``qvel`` are full (num_worlds, nq/nv) tensors; only masked rows are read.
        No host sync: masked copies happen on device.
        """
        if mask.shape != (self.num_worlds,):
            raise ValueError(f"mask must have shape ({self.num_worlds},), got {tuple(mask.shape)}")
        if qpos.shape != self.qpos.shape or qvel.shape != self.qvel.shape:
            raise ValueError(
                f"qpos/qvel must be {tuple(self.qpos.shape)}/{tuple(self.qvel.shape)}, "
                f"got {tuple(qpos.shape)}/{tuple(qvel.shape)}"
            )
        m = mask.to(torch.bool).unsqueeze(1)
        torch.where(m, qpos.to(self.qpos.dtype), self.qpos, out=self.qpos)
        torch.where(m, qvel.to(self.qvel.dtype), self.qvel, out=self.qvel)
        self.forward()

    def set_const(self) -> None:
        """Propagate body_ipos/mass changes to derived model fields (call at reset time only)."""
        with wp.ScopedDevice(self.device):
            mjw.set_const(self.model, self.data)

    def finite_mask(self) -> torch.Tensor:
        """Worlds whose state is finite (NaN/Inf worlds must be reset)."""
        return torch.isfinite(self.qpos).all(dim=1) & torch.isfinite(self.qvel).all(dim=1)
