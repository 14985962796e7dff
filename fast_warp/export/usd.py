"""Rollout -> OpenUSD stage (usd-core), one time sample per frame at the rollout fps.

Geometry is written once under the class prim /Prototypes (visual meshes from the compiled
MuJoCo model, or collision primitives) and referenced by every body Xform, which carries only its
time-sampled translate/orient. Time samples go through the Sdf layer API inside an
Sdf.ChangeBlock. Prim layout: docs/export.md.
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
from pxr import Gf, Sdf, Tf, Usd, UsdGeom, Vt

from fast_warp import robot
from fast_warp.assets import G1_XML
from fast_warp.export.formats import USD_SUFFIXES
from fast_warp.export.rollout import Rollout, RolloutError

VISUAL_GROUP, COLLISION_GROUP = 2, 3
GHOST_COLOR, GHOST_OPACITY = (0.35, 0.65, 1.0), 0.3
FLOOR_COLOR = (0.3, 0.35, 0.4)
MARKERS = {  # name -> (rollout field, ground projection?, colour, radius)
    "com": ("com_w", False, (0.9, 0.1, 0.1), 0.035),
    "com_ground": ("com_w", True, (0.5, 0.05, 0.05), 0.025),
    "cop": ("cop_w", False, (0.1, 0.8, 0.2), 0.03),
    "cop_ground": ("cop_w", True, (0.05, 0.45, 0.1), 0.02),
}
CONTACT_COLOR, CONTACT_RADIUS, CONTACT_HEIGHT = (1.0, 0.6, 0.1), 0.07, 0.004


@dataclass
class GeomSpec:
    """One MuJoCo geom in its body's frame."""

    name: str
    type: int  # mujoco.mjtGeom
    size: np.ndarray  # (3,)
    pos: np.ndarray  # (3,)
    quat: np.ndarray  # (4,) wxyz
    rgba: np.ndarray  # (4,)
    vert: np.ndarray | None = None  # (V,3) mesh vertices in the geom frame
    face: np.ndarray | None = None  # (F,3) int32


@functools.lru_cache(maxsize=1)
def g1_model() -> mujoco.MjModel:
    """The shipped G1 MJCF, compiled without the physics scene (fast_warp.sim pulls in Warp)."""
    model = mujoco.MjModel.from_xml_path(str(G1_XML))
    bodies = tuple(model.body(i).name for i in range(1, model.nbody))
    if bodies != robot.BODY_NAMES:
        raise ValueError(f"{G1_XML}: body order {bodies} differs from fast_warp.robot.BODY_NAMES")
    return model


def body_geoms(model: mujoco.MjModel, group: int) -> list[list[GeomSpec]]:
    """Geoms of one group per robot body (index b = MuJoCo body b + 1)."""
    out: list[list[GeomSpec]] = [[] for _ in range(robot.NUM_BODIES)]
    for g in range(model.ngeom):
        b = int(model.geom_bodyid[g]) - 1
        if b < 0 or int(model.geom_group[g]) != group:
            continue
        gtype, mat = int(model.geom_type[g]), int(model.geom_matid[g])
        rgba = model.mat_rgba[mat] if mat >= 0 else model.geom_rgba[g]
        spec = GeomSpec(
            name=model.geom(g).name,
            type=gtype,
            size=model.geom_size[g].copy(),
            pos=model.geom_pos[g].copy(),
            quat=model.geom_quat[g].copy(),
            rgba=np.array(rgba, dtype=np.float32),
        )
        if gtype == mujoco.mjtGeom.mjGEOM_MESH:
            m = int(model.geom_dataid[g])
            v0, nv = model.mesh_vertadr[m], model.mesh_vertnum[m]
            f0, nf = model.mesh_faceadr[m], model.mesh_facenum[m]
            spec.vert = np.ascontiguousarray(model.mesh_vert[v0 : v0 + nv], dtype=np.float32)
            spec.face = np.ascontiguousarray(model.mesh_face[f0 : f0 + nf], dtype=np.int32)
            spec.name = spec.name or model.mesh(m).name
        out[b].append(spec)
    return out


def _quatf(q_wxyz: np.ndarray) -> Gf.Quatf:
    return Gf.Quatf(float(q_wxyz[0]), float(q_wxyz[1]), float(q_wxyz[2]), float(q_wxyz[3]))


def _color(prim: Usd.Prim, rgb, opacity: float | None = None) -> None:
    pv = UsdGeom.PrimvarsAPI(prim)
    pv.CreatePrimvar("displayColor", Sdf.ValueTypeNames.Color3fArray, UsdGeom.Tokens.constant).Set(
        Vt.Vec3fArray([Gf.Vec3f(*map(float, rgb))])
    )
    if opacity is not None:
        pv.CreatePrimvar("displayOpacity", Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.constant).Set(
            Vt.FloatArray([float(opacity)])
        )


def _set_extent(gprim: UsdGeom.Gprim) -> None:
    gprim.CreateExtentAttr(UsdGeom.Boundable.ComputeExtentFromPlugins(gprim, Usd.TimeCode.Default()))


def _define_geom(stage: Usd.Stage, path: str, g: GeomSpec) -> UsdGeom.Gprim:
    """A USD gprim for one MuJoCo geom, posed in its body frame."""
    t, s = g.type, g.size
    G = mujoco.mjtGeom
    if t == G.mjGEOM_MESH:
        prim = UsdGeom.Mesh.Define(stage, path)
        prim.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(g.vert))
        prim.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(g.face), 3, dtype=np.int32)))
        prim.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(g.face.reshape(-1)))
        prim.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        prim.CreateExtentAttr(
            Vt.Vec3fArray([Gf.Vec3f(*g.vert.min(0).tolist()), Gf.Vec3f(*g.vert.max(0).tolist())])
        )
    elif t == G.mjGEOM_CAPSULE:
        prim = UsdGeom.Capsule.Define(stage, path)
        prim.CreateRadiusAttr(float(s[0]))
        prim.CreateHeightAttr(2.0 * float(s[1]))
        prim.CreateAxisAttr(UsdGeom.Tokens.z)
    elif t == G.mjGEOM_CYLINDER:
        prim = UsdGeom.Cylinder.Define(stage, path)
        prim.CreateRadiusAttr(float(s[0]))
        prim.CreateHeightAttr(2.0 * float(s[1]))
        prim.CreateAxisAttr(UsdGeom.Tokens.z)
    elif t == G.mjGEOM_SPHERE:
        prim = UsdGeom.Sphere.Define(stage, path)
        prim.CreateRadiusAttr(float(s[0]))
    elif t == G.mjGEOM_BOX:
        prim = UsdGeom.Cube.Define(stage, path)
        prim.CreateSizeAttr(2.0)
    else:
        raise NotImplementedError(f"geom {path}: MuJoCo geom type {t} has no USD counterpart here")
    if t != G.mjGEOM_MESH:
        _set_extent(prim)
    prim.AddTranslateOp(UsdGeom.XformOp.PrecisionFloat).Set(Gf.Vec3f(*g.pos.tolist()))
    prim.AddOrientOp().Set(_quatf(g.quat))
    if t == G.mjGEOM_BOX:
        prim.AddScaleOp(UsdGeom.XformOp.PrecisionFloat).Set(Gf.Vec3f(*s.tolist()))
    return prim


def _unique(names: list[str]) -> list[str]:
    out, seen = [], {}
    for n in names:
        n = Tf.MakeValidIdentifier(n)
        k = seen.get(n, 0)
        seen[n] = k + 1
        out.append(n if k == 0 else f"{n}_{k}")
    return out


def _write_prototypes(stage: Usd.Stage, geoms: list[list[GeomSpec]], ghost: bool) -> None:
    """/Prototypes/robot/<body>/<geom> with the model's colours, /Prototypes/ghost/<body> as
    a reference to it with translucent colour overrides."""
    stage.CreateClassPrim("/Prototypes")
    for b, body in enumerate(robot.BODY_NAMES):
        src = f"/Prototypes/robot/{body}"
        UsdGeom.Xform.Define(stage, src)
        names = _unique([g.name or f"geom_{k}" for k, g in enumerate(geoms[b])])
        for name, g in zip(names, geoms[b], strict=True):
            _color(_define_geom(stage, f"{src}/{name}", g).GetPrim(), g.rgba[:3], float(g.rgba[3]))
        if ghost:
            dst = UsdGeom.Xform.Define(stage, f"/Prototypes/ghost/{body}").GetPrim()
            dst.GetReferences().AddInternalReference(src)
            for name in names:
                _color(stage.OverridePrim(f"/Prototypes/ghost/{body}/{name}"), GHOST_COLOR, GHOST_OPACITY)


def _animated_xform(stage: Usd.Stage, path: str, orient: bool = True) -> UsdGeom.Xform:
    x = UsdGeom.Xform.Define(stage, path)
    x.AddTranslateOp(UsdGeom.XformOp.PrecisionFloat)
    if orient:
        x.AddOrientOp(UsdGeom.XformOp.PrecisionFloat)
    return x


def _samples(layer: Sdf.Layer, attr: Sdf.Path, values) -> None:
    """One time sample per frame (time code = frame index)."""
    st = layer.SetTimeSample
    for t, v in enumerate(values):
        st(attr, float(t), v)


def _vec3(a: np.ndarray) -> Vt.Vec3fArray:
    return Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(a, dtype=np.float32))


def _quats(q_wxyz: np.ndarray) -> Vt.QuatfArray:
    # Gf.Quatf is laid out (x, y, z, w) in memory: reorder once, then bulk-convert.
    return Vt.QuatfArray.FromNumpy(np.ascontiguousarray(q_wxyz[:, [1, 2, 3, 0]], dtype=np.float32))


TRANSLATE, ORIENT = "xformOp:translate", "xformOp:orient"


def _bodies(stage: Usd.Stage, root: str, proto: str, instanceable: bool = True) -> list[str]:
    UsdGeom.Xform.Define(stage, root)
    paths = []
    for body in robot.BODY_NAMES:
        p = f"{root}/{body}"
        prim = _animated_xform(stage, p).GetPrim()
        prim.GetReferences().AddInternalReference(f"/Prototypes/{proto}/{body}")
        prim.SetInstanceable(instanceable)
        paths.append(p)
    return paths


def _sample_bodies(layer: Sdf.Layer, paths: list[str], pos: np.ndarray, quat: np.ndarray) -> None:
    for b, p in enumerate(paths):
        _samples(layer, Sdf.Path(f"{p}.{TRANSLATE}"), _vec3(pos[:, b]))
        _samples(layer, Sdf.Path(f"{p}.{ORIENT}"), _quats(quat[:, b]))


def _floor(stage: Usd.Stage, lo: np.ndarray, hi: np.ndarray) -> None:
    floor = UsdGeom.Mesh.Define(stage, "/World/Floor")
    x0, y0, x1, y1 = map(float, (lo[0], lo[1], hi[0], hi[1]))
    pts = [Gf.Vec3f(x0, y0, 0), Gf.Vec3f(x1, y0, 0), Gf.Vec3f(x1, y1, 0), Gf.Vec3f(x0, y1, 0)]
    floor.CreatePointsAttr(Vt.Vec3fArray(pts))
    floor.CreateFaceVertexCountsAttr(Vt.IntArray([4]))
    floor.CreateFaceVertexIndicesAttr(Vt.IntArray([0, 1, 2, 3]))
    floor.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    floor.CreateExtentAttr(Vt.Vec3fArray([pts[0], pts[2]]))
    _color(floor.GetPrim(), FLOOR_COLOR)


def _markers(stage: Usd.Stage, root: str, r: Rollout, w: int) -> list[tuple[Sdf.Path, object]]:
    """CoM/CoP spheres (+ ground projections) and foot contact discs; returns (attr, samples)."""
    jobs = []
    UsdGeom.Scope.Define(stage, root)
    for name, (fld, ground, rgb, radius) in MARKERS.items():
        a = getattr(r, fld)
        if a is None:
            continue
        a = a[w].copy()
        if ground:
            a[:, 2] = 0.0
        s = UsdGeom.Sphere.Define(stage, f"{root}/{name}")
        s.CreateRadiusAttr(radius)
        _set_extent(s)
        s.AddTranslateOp(UsdGeom.XformOp.PrecisionFloat)
        _color(s.GetPrim(), rgb)
        jobs.append((Sdf.Path(f"{root}/{name}.{TRANSLATE}"), _vec3(a)))
    if r.contact is not None:
        for k, side in enumerate(("left", "right")):
            disc = UsdGeom.Cylinder.Define(stage, f"{root}/{side}_contact")
            disc.CreateRadiusAttr(CONTACT_RADIUS)
            disc.CreateHeightAttr(CONTACT_HEIGHT)
            disc.CreateAxisAttr(UsdGeom.Tokens.z)
            _set_extent(disc)
            disc.AddTranslateOp(UsdGeom.XformOp.PrecisionFloat)
            disc.CreateVisibilityAttr()
            _color(disc.GetPrim(), CONTACT_COLOR)
            foot = r.body_pos_w[w, :, robot.body_index(robot.FEET_BODIES[k])].copy()
            foot[:, 2] = 0.5 * CONTACT_HEIGHT
            vis = [
                UsdGeom.Tokens.inherited if c > 0.5 else UsdGeom.Tokens.invisible for c in r.contact[w, :, k]
            ]
            jobs.append((Sdf.Path(f"{root}/{side}_contact.{TRANSLATE}"), _vec3(foot)))
            jobs.append((Sdf.Path(f"{root}/{side}_contact.visibility"), vis))
    return jobs


def export_usd(
    rollout: Rollout,
    path: str | os.PathLike,
    *,
    meshes: bool = True,
    ghost: bool = True,
    worlds: list[int] | None = None,
    spacing: float = 1.5,
) -> Path:
    """Write ``rollout`` as a USD stage (.usd/.usdc binary, .usda text) atomically; returns the path.

    meshes: visual meshes (else collision primitives); ghost: draw the reference translucent
    (if the rollout has one); worlds: indices to export (default all), placed ``spacing`` m apart
    along +y.
    """
    rollout.validate()
    path = Path(path)
    if path.suffix not in USD_SUFFIXES:
        raise ValueError(f"{path}: USD path must end in .usd, .usda or .usdc")
    idx = list(range(rollout.num_worlds)) if worlds is None else [int(w) for w in worlds]
    if not idx or min(idx) < 0 or max(idx) >= rollout.num_worlds:
        raise RolloutError(f"rollout: worlds {idx} out of range for {rollout.num_worlds} worlds")
    ghost = ghost and rollout.has_reference
    T = rollout.num_frames

    layer = Sdf.Layer.CreateAnonymous(f"fast_warp_export{path.suffix}")
    stage = Usd.Stage.Open(layer)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.SetTimeCodesPerSecond(float(rollout.fps))
    stage.SetFramesPerSecond(float(rollout.fps))
    stage.SetStartTimeCode(0.0)
    stage.SetEndTimeCode(float(T - 1))
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    layer.customLayerData = {
        "fast_warp": {
            "fps": float(rollout.fps),
            "worlds": Vt.IntArray(idx),
            "names": Vt.StringArray([str(n) for n in rollout.names]),
        }
    }
    _write_prototypes(stage, body_geoms(g1_model(), VISUAL_GROUP if meshes else COLLISION_GROUP), ghost)

    jobs: list[tuple[list[str], np.ndarray, np.ndarray]] = []
    other: list[tuple[Sdf.Path, object]] = []
    lo, hi = np.full(2, np.inf), np.full(2, -np.inf)
    for k, w in enumerate(idx):
        env = f"/World/env_{w}"
        offset = np.array([0.0, k * spacing, 0.0])
        UsdGeom.Xform.Define(stage, env).AddTranslateOp().Set(Gf.Vec3d(*offset.tolist()))
        jobs.append((_bodies(stage, f"{env}/robot", "robot"), rollout.body_pos_w[w], rollout.body_quat_w[w]))
        if ghost:
            jobs.append(
                (
                    _bodies(stage, f"{env}/ghost", "ghost"),
                    rollout.ref_body_pos_w[w],
                    rollout.ref_body_quat_w[w],
                )
            )
        other += _markers(stage, f"{env}/markers", rollout, w)
        xy = rollout.body_pos_w[w, :, :, :2].reshape(-1, 2) + offset[:2]
        lo, hi = np.minimum(lo, xy.min(0)), np.maximum(hi, xy.max(0))
    _floor(stage, lo - 1.0, hi + 1.0)

    with Sdf.ChangeBlock():
        for paths, pos, quat in jobs:
            _sample_bodies(layer, paths, pos, quat)
        for attr, values in other:
            _samples(layer, attr, values)

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp{path.suffix}")
    try:
        if not layer.Export(str(tmp)):
            raise OSError(f"{path}: USD export failed")
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path
