"""The G1 scene, built with ``mujoco.MjSpec`` from the shipped MJCF.

Adds what mjlab adds at load time: a floor, 29 position actuators with per-motor armature,
stiffness, damping and effort limits (``fast_warp.robot``), the collision setup of mjlab's
``FULL_COLLISION`` (self-collisions on with condim 1, foot capsules condim 3, priority 1,
friction 0.6) and the tracking task's solver options.

``SceneConfig.collisions`` picks which geom pairs may touch (docs/backends.md, "Collision modes"):
``full`` (the default, mjlab's FULL_COLLISION), ``floor`` (robot vs floor only) or ``corpus`` (floor
plus the self-collision body pairs that come close in the reference motions, listed by
``python -m fast_warp.sim.contact_pairs``). Contact parameters are the same in every mode; only the
set of pairs differs.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Literal

import mujoco
import numpy as np

from fast_warp import robot
from fast_warp.assets import G1_XML

FOOT_GEOM_RE = re.compile(r"^(left|right)_foot[1-7]_collision$")
FLOOR_NAME = "floor"
COLLISION_MODES = ("full", "floor", "corpus")
# The self-collision list ``collisions=corpus`` reads (derived from the base's training corpus).
CONTACT_PAIRS_YAML = Path(__file__).resolve().parent.parent / "data" / "contact_pairs_g1moves.yaml"


@dataclass
class SceneConfig:
    timestep: float = 0.005  # s, physics step
    iterations: int = 10  # Newton solver iterations
    ls_iterations: int = 20  # line-search iterations
    foot_friction: float = 0.6
    floor_friction: float = 1.0
    # full: every robot geom pair MuJoCo does not filter (mjlab FULL_COLLISION); floor: robot vs floor
    # only; corpus: floor + the self-collision body pairs listed in contact_pairs
    collisions: Literal["full", "floor", "corpus"] = "full"
    contact_pairs: Path = CONTACT_PAIRS_YAML  # self-collision list of collisions=corpus
    xml: Path = G1_XML

    # Keys earlier versions stored (checkpoints, config.json) -> today's fields (config_cli.from_dict):
    # self_collisions=True was today's full, False today's floor (robot contype 0, conaffinity 1).
    LEGACY_FIELDS: ClassVar[dict[str, Callable[[Any], dict[str, Any]]]] = {
        "self_collisions": lambda on: {"collisions": "full" if _as_bool(on, "self_collisions") else "floor"},
    }

    def __post_init__(self) -> None:
        # A checkpoint stores these paths as absolute paths of the checkout that trained it; on another
        # machine they point nowhere, so a missing path to a bundled file means this install's copy.
        self.xml = _this_install(self.xml, G1_XML)
        self.contact_pairs = _this_install(self.contact_pairs, CONTACT_PAIRS_YAML)
        bad = []
        if not (self.timestep > 0 and self.timestep <= 0.05):  # NaN fails too
            bad.append(f"sim.scene.timestep {self.timestep!r} must be in (0, 0.05] s")
        bad += [f"sim.scene.{k} {getattr(self, k)!r} must be >= 1" for k in ("iterations", "ls_iterations")
                if not getattr(self, k) >= 1]  # fmt: skip
        bad += [f"sim.scene.{k} {getattr(self, k)!r} must be > 0" for k in ("foot_friction", "floor_friction")
                if not getattr(self, k) > 0]  # fmt: skip
        if self.collisions not in COLLISION_MODES:
            bad.append(
                f"sim.scene.collisions {self.collisions!r} must be one of {', '.join(COLLISION_MODES)}"
            )
        if bad:
            raise ValueError("; ".join(bad))


def _this_install(path: Path | str, bundled: Path) -> Path:
    """``path``, or ``bundled`` where ``path`` names the same bundled file (same last three path parts,
    e.g. ``assets/unitree_g1/g1.xml``) in another checkout or install that is not on this machine.

    The root of that checkout must be gone too: a missing file inside a folder that exists is a user's
    own file, and the scene build then names it instead of silently loading ours."""
    path = Path(path)
    same_file = len(path.parts) > 3 and path.parts[-3:] == bundled.parts[-3:]
    if path != bundled and same_file and not path.exists() and not path.parents[2].exists():
        return bundled
    return path


def _as_bool(value: Any, name: str) -> bool:
    from fast_warp.config_cli import convert

    return convert(value, bool, name)


def build_spec(cfg: SceneConfig | None = None) -> mujoco.MjSpec:
    cfg = cfg or SceneConfig()
    if not Path(cfg.xml).is_file():
        raise FileNotFoundError(f"sim.scene.xml: no MJCF file at {cfg.xml}")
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
        # A pair collides if contype of one & conaffinity of the other: contype 0 on every robot geom
        # leaves robot-robot pairs out while the floor (contype 1) still meets every robot geom.
        geom.contype = 0 if cfg.collisions == "floor" else 1
        geom.conaffinity = 1
    if cfg.collisions == "corpus":
        _exclude_unlisted(spec, cfg.contact_pairs)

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


def _exclude_unlisted(spec: mujoco.MjSpec, pairs_file: Path) -> None:
    """``<exclude>`` every robot body pair that has collision geoms and no geom pair in ``pairs_file``.

    Excludes work on body pairs, so a listed geom pair keeps every geom pair of its two bodies (a foot
    has 7 capsules): a superset of the list, with the same contact parameters as ``full``. mujoco-warp
    applies excludes when it builds its static broadphase pair list (``put_model``), so an excluded
    pair costs nothing per step.
    """
    from fast_warp.sim.contact_pairs import load_pairs  # the list's reader, beside its writer

    geom_body = {g.name: g.parent.name for g in spec.geoms if g.name.endswith("_collision")}
    listed = load_pairs(pairs_file).geom_pairs
    unknown = sorted({g for pair in listed for g in pair} - set(geom_body))
    if unknown:
        raise ValueError(f"{pairs_file}: no collision geom named {', '.join(unknown)} in the scene")
    keep = {frozenset((geom_body[a], geom_body[b])) for a, b in listed}
    bodies = sorted(set(geom_body.values()), key=list(geom_body.values()).index)
    already = {frozenset((e.bodyname1, e.bodyname2)) for e in spec.excludes}
    for i, b1 in enumerate(bodies):
        for b2 in bodies[i + 1 :]:
            if frozenset((b1, b2)) not in keep | already:
                spec.add_exclude(bodyname1=b1, bodyname2=b2)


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
