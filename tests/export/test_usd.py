from __future__ import annotations

import mujoco
import numpy as np
import pytest
from pxr import Tf, Usd, UsdGeom, UsdValidation

from fast_warp import robot
from fast_warp.export.rollout import RolloutError
from fast_warp.export.usd import COLLISION_GROUP, body_geoms, export_usd, g1_model

from .conftest import make_rollout


def _open(path, capfd) -> Usd.Stage:
    """Open a stage; fail on any USD error or on anything written to stderr (USD warnings)."""
    capfd.readouterr()
    mark = Tf.Error.Mark()
    stage = Usd.Stage.Open(str(path))
    assert stage is not None and mark.IsClean(), [e.commentary for e in mark.GetErrors()]
    assert capfd.readouterr().err == ""
    return stage


@pytest.fixture(scope="module")
def stage_path(rollout, tmp_path_factory):
    return export_usd(rollout, tmp_path_factory.mktemp("usd") / "r.usd", spacing=2.0)


def _proxy(stage: Usd.Stage, path: str) -> Usd.Prim:
    prim = stage.GetPrimAtPath(path)
    assert prim.IsValid(), path
    return prim


def _children(prim: Usd.Prim) -> list[Usd.Prim]:
    return list(prim.GetFilteredChildren(Usd.TraverseInstanceProxies()))


def test_metadata(rollout, stage_path, capfd):
    stage = _open(stage_path, capfd)
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert stage.GetTimeCodesPerSecond() == rollout.fps and stage.GetFramesPerSecond() == rollout.fps
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (0.0, rollout.num_frames - 1.0)
    assert stage.GetDefaultPrim().GetPath() == "/World"
    assert list(stage.GetRootLayer().customLayerData["fast_warp"]["names"]) == rollout.names
    ctx = UsdValidation.ValidationContext(UsdValidation.ValidationRegistry().GetOrLoadAllValidators())
    assert [e.GetMessage() for e in ctx.Validate(stage)] == []


def test_body_samples_equal_rollout(rollout, stage_path, capfd):
    stage = _open(stage_path, capfd)
    frames = list(range(rollout.num_frames))
    for w in range(rollout.num_worlds):
        for kind, pos, quat in (
            ("robot", rollout.body_pos_w, rollout.body_quat_w),
            ("ghost", rollout.ref_body_pos_w, rollout.ref_body_quat_w),
        ):
            for b, body in enumerate(robot.BODY_NAMES):
                prim = _proxy(stage, f"/World/env_{w}/{kind}/{body}")
                tr, ori = prim.GetAttribute("xformOp:translate"), prim.GetAttribute("xformOp:orient")
                assert tr.GetTimeSamples() == frames and ori.GetTimeSamples() == frames
                got_p = np.array([tr.Get(t) for t in frames])
                got_q = np.array([[q.GetReal(), *q.GetImaginary()] for q in (ori.Get(t) for t in frames)])
                np.testing.assert_allclose(got_p, pos[w, :, b], atol=1e-6, rtol=0)
                np.testing.assert_allclose(got_q, quat[w, :, b], atol=1e-6, rtol=0)


def test_mesh_vertices_land_where_mujoco_puts_them(rollout, stage_path, capfd):
    """World-space mesh points from the stage == MuJoCo's geom poses of the same qpos (+ world offset)."""
    stage = _open(stage_path, capfd)
    model = g1_model()
    data = mujoco.MjData(model)
    cache = UsdGeom.XformCache()
    w, t = 1, rollout.num_frames - 1
    data.qpos[:] = rollout.qpos[w, t]
    mujoco.mj_kinematics(model, data)
    cache.SetTime(float(t))
    geoms = [g for g in range(model.ngeom) if model.geom_group[g] == 2 and model.geom_bodyid[g] > 0]
    meshes = [p for b in robot.BODY_NAMES for p in _children(_proxy(stage, f"/World/env_{w}/robot/{b}"))]
    assert len(meshes) == len(geoms)
    for g, prim in zip(geoms, meshes, strict=True):
        pts = np.array(UsdGeom.Mesh(prim).GetPointsAttr().Get())
        m = np.array(cache.GetLocalToWorldTransform(prim))  # row-vector convention: p' = [p, 1] @ M
        got = pts @ m[:3, :3] + m[3, :3]
        want = pts @ data.geom_xmat[g].reshape(3, 3).T + data.geom_xpos[g] + [0.0, 2.0 * w, 0.0]
        np.testing.assert_allclose(got, want, atol=2e-5)


def test_ghost_colour_markers_and_contacts(rollout, stage_path, capfd):
    stage = _open(stage_path, capfd)
    pv = UsdGeom.PrimvarsAPI
    robot_mesh = _children(_proxy(stage, "/World/env_0/robot/pelvis"))[0]
    ghost_mesh = _children(_proxy(stage, "/World/env_0/ghost/pelvis"))[0]
    assert list(pv(robot_mesh).GetPrimvar("displayOpacity").Get()) == [1.0]
    assert list(pv(ghost_mesh).GetPrimvar("displayOpacity").Get()) == pytest.approx([0.3])
    frames = range(rollout.num_frames)
    com = np.array(
        [_proxy(stage, "/World/env_1/markers/com").GetAttribute("xformOp:translate").Get(t) for t in frames]
    )
    np.testing.assert_allclose(com, rollout.com_w[1], atol=1e-6)
    ground = _proxy(stage, "/World/env_1/markers/com_ground").GetAttribute("xformOp:translate")
    np.testing.assert_allclose([ground.Get(t) for t in frames], rollout.com_w[1] * [1, 1, 0], atol=1e-6)
    for k, side in enumerate(("left", "right")):
        disc = UsdGeom.Imageable(_proxy(stage, f"/World/env_0/markers/{side}_contact"))
        vis = [disc.ComputeVisibility(t) == UsdGeom.Tokens.inherited for t in frames]
        assert vis == [bool(c) for c in rollout.contact[0, :, k]]
    assert 0 < rollout.contact.mean() < 1  # both states occur in the fixture


def test_capsules_worlds_and_no_ghost(rollout, tmp_path, capfd):
    path = export_usd(rollout, tmp_path / "c.usda", meshes=False, ghost=False, worlds=[1])
    stage = _open(path, capfd)
    assert not stage.GetPrimAtPath("/World/env_0") and not stage.GetPrimAtPath("/World/env_1/ghost")
    assert stage.GetPrimAtPath("/World/env_1").GetAttribute("xformOp:translate").Get() == (0, 0, 0)
    model = g1_model()
    specs = body_geoms(model, COLLISION_GROUP)
    b = robot.body_index("left_knee_link")
    prims = _children(_proxy(stage, f"/World/env_1/robot/{robot.BODY_NAMES[b]}"))
    assert len(prims) == len(specs[b]) > 0
    for spec, prim in zip(specs[b], prims, strict=True):
        assert spec.type == mujoco.mjtGeom.mjGEOM_CAPSULE and prim.IsA(UsdGeom.Capsule)
        cap = UsdGeom.Capsule(prim)
        assert cap.GetRadiusAttr().Get() == pytest.approx(spec.size[0])
        assert cap.GetHeightAttr().Get() == pytest.approx(2 * spec.size[1])
    n_caps = sum(1 for p in stage.Traverse(Usd.TraverseInstanceProxies()) if p.IsA(UsdGeom.Capsule))
    assert n_caps == sum(
        model.geom_type[model.geom_group == COLLISION_GROUP] == mujoco.mjtGeom.mjGEOM_CAPSULE
    )


def test_refuses_empty_and_nan(tmp_path):
    r = make_rollout(num_worlds=1, num_frames=3, reference=False)
    r.qpos[0, 1, 9] = np.inf
    with pytest.raises(RolloutError, match="'qpos' is not finite at world 0, frame 1"):
        export_usd(r, tmp_path / "bad.usd")
    r.qpos[0, 1, 9] = 0.0
    r.body_pos_w = r.body_pos_w[:, :0]
    with pytest.raises(RolloutError, match="'body_pos_w' is empty"):
        export_usd(r, tmp_path / "bad.usd")
    assert list(tmp_path.iterdir()) == []
