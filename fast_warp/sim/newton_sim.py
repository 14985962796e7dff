"""N G1 worlds on Newton's ``SolverMuJoCo``: the same scene and views as ``BatchedSim``.

Newton builds the worlds (``ModelBuilder.add_mjcf`` of our scene's MJCF, ``replicate``) and
compiles them into its own mujoco-warp ``Model``/``Data``; physics steps go through
``SolverMuJoCo.step``. All our views alias that internal ``Data`` (MuJoCo layout: world body
first, wxyz), so the task kernels run unchanged. Newton's own ``State`` (xyzw quaternions, its
body order) stays private: before each policy step it is pulled from ``data`` (the env writes
``qpos``/``qvel`` for resets and pushes), and Newton converts it back at every substep.
``ctrl`` is handed to Newton by aliasing ``control.mujoco.ctrl`` to ``data.ctrl``.
"""

from __future__ import annotations

import time

import mujoco
import mujoco_warp as mjw
import newton
import numpy as np
import torch
import warp as wp

from fast_warp.sim.batched import BatchedSim, SimConfig, default_device
from fast_warp.sim.scene import SceneConfig, build_spec, check_model


def collision_spec(cfg: SceneConfig | None = None) -> mujoco.MjSpec:
    """Our scene without visual-only geoms and meshes: what Newton hands to MuJoCo."""
    spec = build_spec(cfg)
    for geom in [g for g in spec.geoms if g.contype == 0 and g.conaffinity == 0]:
        spec.delete(geom)
    for mesh in list(spec.meshes):
        spec.delete(mesh)
    return spec


def _leaf(label: str) -> str:
    return label.rsplit("/", 1)[-1]


class NewtonSim:
    """Batched G1 simulation through Newton. Torch views (``self.qpos`` …) alias Warp memory."""

    def __init__(self, cfg: SimConfig | None = None):
        self.cfg = cfg = cfg or SimConfig()
        if cfg.num_worlds < 1:
            raise ValueError(f"num_worlds must be >= 1, got {cfg.num_worlds}")
        if cfg.scene.collisions != "full":
            # add_mjcf(enable_self_collisions=True) sets its own filtering; only full is checked against
            # BatchedSim's pair list (tests/sim/test_newton_backend.py)
            raise ValueError(
                f"sim.scene.collisions {cfg.scene.collisions!r}: the newton backend runs only 'full'; "
                "use env.backend mujoco_warp for floor or corpus"
            )
        self.device = wp.get_device(cfg.device or default_device())
        self.torch_device = (
            torch.device("cuda", self.device.ordinal) if self.device.is_cuda else torch.device("cpu")
        )
        self.num_worlds = cfg.num_worlds
        self.dt = cfg.scene.timestep * cfg.substeps
        spec = collision_spec(cfg.scene)
        self.mjm: mujoco.MjModel = spec.compile()
        check_model(self.mjm)
        with wp.ScopedDevice(self.device):
            if self.device.is_cuda:
                wp.set_mempool_enabled(self.device, True)
            self.newton_model = self._build_newton(spec.to_xml())
            opt = self.mjm.opt
            self.solver = newton.solvers.SolverMuJoCo(
                self.newton_model,
                nconmax=cfg.nconmax,
                njmax=cfg.njmax,
                iterations=int(opt.iterations),
                ls_iterations=int(opt.ls_iterations),
                solver=int(opt.solver),
                integrator=int(opt.integrator),
                cone=int(opt.cone),
                impratio=float(opt.impratio),
                tolerance=float(opt.tolerance),
                ls_tolerance=float(opt.ls_tolerance),
                enable_multiccd=not (opt.disableflags & mujoco.mjtDisableBit.mjDSBL_MULTICCD),
                kinematic_switchable_roots=False,  # no weld per root: same constraint set as our scene
            )
            self.model, self.data = self.solver.mjw_model, self.solver.mjw_data
            # Iteration budgets are hit by design (see BatchedSim).
            self.model.opt.warn_overflow &= ~(
                int(mjw.OverflowType.ITERATIONS) | int(mjw.OverflowType.LS_ITERATIONS)
            )
            self.model.opt.deterministic = int(mjw.DeterminismType.ALL if cfg.deterministic else 0)
            self._state, self._state_next = self.newton_model.state(), self.newton_model.state()
            self._control = self.newton_model.control()
            self._control.mujoco.ctrl = self.data.ctrl.flatten()  # CTRL_DIRECT reads data.ctrl itself
        self._check_layout()
        self._bind_views()
        self._graph = None
        self.reset_to_default()

    def _build_newton(self, xml: str) -> newton.Model:
        robot = newton.ModelBuilder()
        robot.rigid_gap = 0.0  # Newton's 0.1 m default would become MuJoCo geom gap; ours is 0
        # ctrl_direct: MJCF position actuators stay MuJoCo actuators fed by ctrl (kp, kv, forcerange).
        robot.add_mjcf(xml, ctrl_direct=True, parse_visuals=False, enable_self_collisions=True)
        scene = newton.ModelBuilder()
        scene.replicate(robot, self.num_worlds)  # one Newton world per copy, all at the origin
        return scene.finalize(device=self.device)

    def _check_layout(self) -> None:
        """Fail loudly unless Newton's compiled model has our body, joint, geom and actuator order."""
        s, nm, mjm, got = self.solver, self.newton_model, self.mjm, self.solver.mj_model
        bodies = ["world"] + [_leaf(nm.body_label[i]) for i in s.mjc_body_to_newton.numpy()[0, 1:]]
        geoms = [_leaf(nm.shape_label[i]) for i in s.mjc_geom_to_newton_shape.numpy()[0]]
        ours_b = [mjm.body(i).name for i in range(mjm.nbody)]
        ours_g = [mjm.geom(i).name for i in range(mjm.ngeom)]
        if bodies != ours_b or geoms != ours_g:
            raise RuntimeError(f"Newton's MuJoCo model reorders bodies or geoms:\n{bodies}\n{geoms}")
        if (got.nq, got.nv, got.nu, got.neq) != (mjm.nq, mjm.nv, mjm.nu, mjm.neq):
            raise RuntimeError("Newton's MuJoCo model has other joint, actuator or equality counts")
        if not np.array_equal(s.mjc_actuator_to_newton_idx.numpy(), np.arange(mjm.nu)):
            raise RuntimeError("Newton's actuator order differs from ours: ctrl aliasing would be wrong")
        for f in (
            "geom_bodyid",
            "geom_type",
            "geom_contype",
            "geom_conaffinity",
            "geom_condim",
            "geom_priority",
            "jnt_type",  # the env's fused kinematics checks ours (kernels/kinematics.check_supported)
            "nmocap",
        ):
            if not np.allclose(getattr(got, f), getattr(mjm, f), rtol=1e-5, atol=1e-7):
                raise RuntimeError(f"Newton's MuJoCo model differs from ours in {f}")

    # Same views and accessors as BatchedSim: both alias a mujoco-warp Model/Data.
    _bind_views = BatchedSim._bind_views
    joint_pos = BatchedSim.joint_pos
    joint_vel = BatchedSim.joint_vel

    def newton_body_q(self) -> torch.Tensor:
        """Newton's body poses (num_worlds, 30, 7): position + xyzw quaternion, Newton body order."""
        self._pull_state()
        return wp.to_torch(self._state.body_q).view(self.num_worlds, -1, 7)

    # ------------------------------------------------------------------------- stepping
    def _pull_state(self) -> None:
        # data.qpos/qvel → Newton State (MuJoCo → Newton coordinates, then Newton's FK). Private
        # Newton API: the exact inverse of the push SolverMuJoCo.step does at every substep.
        self.solver._update_newton_state(self.newton_model, self._state, self.data, state_prev=self._state)

    def _substeps(self) -> None:
        self._pull_state()
        s0, s1 = self._state, self._state_next
        for _ in range(self.cfg.substeps):
            self.solver.step(s0, s1, self._control, None, self.cfg.scene.timestep)
            s0, s1 = s1, s0

    def step(self) -> None:
        """Advance one policy step (``substeps`` physics steps) with the current ``ctrl``."""
        with wp.ScopedDevice(self.device):
            if not (self.device.is_cuda and self.cfg.use_graph):
                self._substeps()
                return
            if self._graph is None:
                self._substeps()  # warm-up: compiles kernels, lets Newton and mujoco-warp allocate
                with wp.ScopedCapture() as capture:
                    self._substeps()
                self._graph = capture.graph
            wp.capture_launch(self._graph)

    def forward(self) -> None:
        """Recompute kinematics, contacts and derived quantities for the current state."""
        with wp.ScopedDevice(self.device):
            mjw.forward(self.model, self.data)

    # --------------------------------------------------------------------------- resets
    # Same semantics as BatchedSim: they act on ``data``, which the next step pulls into Newton.
    reset_to_default = BatchedSim.reset_to_default
    reset_worlds = BatchedSim.reset_worlds
    finite_mask = BatchedSim.finite_mask

    def default_qpos(self) -> np.ndarray:
        return self.mjm.key("default").qpos.astype(np.float64)

    def set_const(self) -> None:
        """Propagate body_ipos/mass changes to derived model fields (call at reset time only)."""
        with wp.ScopedDevice(self.device):
            mjw.set_const(self.model, self.data)


def _time_steps(sim, steps: int) -> float:
    sim.step()  # warm-up (graph capture)
    wp.synchronize_device(sim.device)
    t0 = time.perf_counter()
    for _ in range(steps):
        sim.step()
    wp.synchronize_device(sim.device)
    return time.perf_counter() - t0


def bench_newton(worlds: int = 4096, steps: int = 200, device: str | None = None) -> dict:
    """Env steps/s of NewtonSim next to BatchedSim, same process, same worlds and settings."""
    row: dict = dict(worlds=worlds, steps=steps)
    for name, cls in (("batched", BatchedSim), ("newton", NewtonSim)):
        t0 = time.perf_counter()
        sim = cls(SimConfig(num_worlds=worlds, device=device))
        row[f"{name}_build_s"] = time.perf_counter() - t0
        row[f"{name}_env_sps"] = worlds * steps / _time_steps(sim, steps)
        row[f"{name}_finite"] = bool(sim.finite_mask().all())
        del sim
    row["newton_over_batched"] = row["newton_env_sps"] / row["batched_env_sps"]
    return row
