"""The G1 scene, built with ``mujoco.MjSpec`` from the shipped MJCF.

Adds what mjlab adds at load time: a floor, 29 position actuators with per-motor armature,
stiffness, damping and effort limits (``fast_warp.robot``), the collision setup of mjlab's
``FULL_COLLISION`` (self-collisions on with condim 1, foot capsules condim 3, priority 1,
friction 0.6) and the tracking task's solver options.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from fast_warp import robot
from fast_warp.assets import G1_XML

FOOT_GEOM_RE = re.compile(r"^(left|right)_foot[1-7]_collision$")
FLOOR_NAME = "floor"


@dataclass
class SceneConfig:
    timestep: float = 0.005  # s, physics step
    iterations: int = 10  # Newton solver iterations
    ls_iterations: int = 20  # line-search iterations
    foot_friction: float = 0.6
    floor_friction: float = 1.0
    self_collisions: bool = True
    xml: Path = G1_XML

    def __post_init__(self) -> None:
        bad = []
        if not (self.timestep > 0 and self.timestep <= 0.05):  # NaN fails too
            bad.append(f"sim.scene.timestep {self.timestep!r} must be in (0, 0.05] s")
        bad += [f"sim.scene.{k} {getattr(self, k)!r} must be >= 1" for k in ("iterations", "ls_iterations")
                if not getattr(self, k) >= 1]  # fmt: skip
        bad += [f"sim.scene.{k} {getattr(self, k)!r} must be > 0" for k in ("foot_friction", "floor_friction")
                if not getattr(self, k) > 0]  # fmt: skip
        if bad:
            raise ValueError("; ".join(bad))


def build_spec(cfg: SceneConfig | None = None) -> mujoco.MjSpec:
    cfg = cfg or SceneConfig()
    spec = mujoco.MjSpec.from_file(str(cfg.xml))
    spec.option.timestep = cfg.timestep
    spec.option.iterations = cfg.iterations
    spec.option.ls_iterations = cfg.ls_iterations
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_PYRAMIDAL
    spec.option.solver = mujoco.mjtSolver.mjSOL_NEWTON

    for geom in spec.geoms:
        if not geom.name.endswith("_collision"):
            continue
        if FOOT_GEOM_RE.match(geom.name):
            geom.condim, geom.priority = 3, 1
            geom.friction[0] = cfg.foot_friction
        else:
            geom.condim, geom.priority = 1, 0
        geom.contype = 1 if cfg.self_collisions else 0
        geom.conaffinity = 1

    floor = spec.worldbody.add_geom(
        name=FLOOR_NAME, type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 0.05], rgba=[0.3, 0.35, 0.4, 1]
    )
    floor.friction[0] = cfg.floor_friction
    floor.contype, floor.conaffinity, floor.condim = 1, 1, 3
    spec.worldbody.add_light(pos=[0, 0, 3], dir=[0, 0, -1], type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)

    for j, name in enumerate(robot.JOINT_NAMES):
        spec.joint(name).armature = float(robot.ARMATURE[j])
        act = spec.add_actuator(name=name.removesuffix("_joint"), target=name)
        act.trntype = mujoco.mjtTrn.mjTRN_JOINT
        kp, kd, tau = float(robot.STIFFNESS[j]), float(robot.DAMPING[j]), float(robot.EFFORT_LIMIT[j])
        act.set_to_position(kp=kp, kv=kd)
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-tau, tau]
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE

    key = spec.add_key(name="default")
    qpos = np.zeros(7 + robot.NUM_JOINTS)
    qpos[2], qpos[3] = robot.DEFAULT_ROOT_HEIGHT, 1.0
    qpos[7:] = robot.DEFAULT_JOINT_POS
    key.qpos = qpos.tolist()
    key.ctrl = robot.DEFAULT_JOINT_POS.tolist()
    return spec


def build_model(cfg: SceneConfig | None = None) -> mujoco.MjModel:
    model = build_spec(cfg).compile()
    check_model(model)
    return model


def check_model(model: mujoco.MjModel) -> None:
    """Fail loudly if the compiled scene is not the 29-DoF G1 the rest of the code expects."""
    joints = tuple(model.joint(i).name for i in range(1, model.njnt))
    if joints != robot.JOINT_NAMES:
        raise ValueError(f"scene joint order {joints} differs from fast_warp.robot.JOINT_NAMES")
    bodies = tuple(model.body(i).name for i in range(1, model.nbody))
    if bodies != robot.BODY_NAMES:
        raise ValueError(f"scene body order {bodies} differs from fast_warp.robot.BODY_NAMES")
    if model.nu != robot.NUM_JOINTS or model.nq != 7 + robot.NUM_JOINTS:
        raise ValueError(f"expected 29 actuators and nq=36, got nu={model.nu} nq={model.nq}")


def geom_ids(model: mujoco.MjModel, pattern: re.Pattern[str]) -> np.ndarray:
    return np.array(
        [i for i in range(model.ngeom) if pattern.match(model.geom(i).name or "")], dtype=np.int32
    )
