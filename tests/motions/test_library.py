import json
from dataclasses import replace

import numpy as np
import pytest
import warp as wp

from fast_warp import robot
from fast_warp.motions.annotate import annotate
from fast_warp.motions.format import ARRAY_FIELDS, MotionFormatError
from fast_warp.motions.library import MotionLibrary
from fast_warp.npquat import quat_mul, quat_to_rotvec

from .conftest import walking_clip


@pytest.fixture(scope="module")
def motions(walk_motion):
    other = annotate(*walking_clip(37, seed=3), 50.0, name="short")
    return [walk_motion, other]


@pytest.fixture(scope="module")
def lib(motions):
    return MotionLibrary.from_motions(motions, "cpu")


def test_layout_dtypes_and_torch_views(lib, motions):
    total = sum(m.num_frames for m in motions)
    assert (lib.num_clips, lib.num_frames, lib.fps, lib.names) == (2, total, 50.0, ["walk", "short"])
    assert lib.body_pos_w.dtype == wp.vec3 and lib.body_pos_w.shape == (total, robot.NUM_BODIES)
    assert lib.body_quat_w.dtype == wp.quat and lib.com_w.shape == (total,) and lib.cop_w.dtype == wp.vec3
    assert lib.joint_pos.dtype == wp.float32 and lib.joint_pos.shape == (total, robot.NUM_JOINTS)
    assert lib.contact.shape == (total, 2) and lib.clip_start.dtype == wp.int32
    np.testing.assert_array_equal(lib.clip_start.numpy(), [0, 60])
    np.testing.assert_array_equal(lib.clip_length.numpy(), [60, 37])
    np.testing.assert_allclose(lib.durations, [59 / 50, 36 / 50])
    assert lib.torch.body_quat_w.shape == (total, robot.NUM_BODIES, 4)
    for name in ARRAY_FIELDS:  # torch views alias the Warp arrays and hold the clips back to back
        view = getattr(lib.torch, name)
        assert view.data_ptr() == getattr(lib, name).ptr
        np.testing.assert_array_equal(view[60:].numpy(), getattr(motions[1], name))
    np.testing.assert_array_equal(lib.body_quat_w.numpy()[60 + 5], motions[1].body_quat_w[5])  # wxyz kept


def test_frame_numpy_exact_interpolated_and_clamped(lib, motions):
    m = motions[1]
    exact = lib.frame_numpy(1, 10 / 50)
    for name in ARRAY_FIELDS:
        np.testing.assert_allclose(exact[name], getattr(m, name)[10], atol=1e-7, err_msg=name)
    mid = lib.frame_numpy(1, 10.25 / 50)
    np.testing.assert_allclose(mid["joint_pos"], 0.75 * m.joint_pos[10] + 0.25 * m.joint_pos[11], atol=1e-6)
    q0, q1, q = (x.astype(np.float64) for x in (m.body_quat_w[10], m.body_quat_w[11], mid["body_quat_w"]))
    conj = np.array([1, -1, -1, -1.0])
    np.testing.assert_allclose(  # slerp: a quarter of the way along the relative rotation
        quat_to_rotvec(quat_mul(q, q0 * conj)), 0.25 * quat_to_rotvec(quat_mul(q1, q0 * conj)), atol=1e-6
    )
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-12)
    np.testing.assert_allclose(lib.frame_numpy(1, 99.0)["com_w"], m.com_w[-1], atol=1e-7)
    np.testing.assert_allclose(lib.frame_numpy(1, -1.0)["com_w"], m.com_w[0], atol=1e-7)
    with pytest.raises(IndexError):
        lib.frame_numpy(2, 0.0)


def test_from_files_directory_and_errors(tmp_path, motions):
    for m in motions:
        m.save(tmp_path / f"{m.name}.npz")
    lib = MotionLibrary.from_files(tmp_path, "cpu")
    assert lib.names == ["short", "walk"]  # sorted by file name
    assert MotionLibrary.from_files([tmp_path / "walk.npz"], "cpu").num_frames == 60
    with pytest.raises(MotionFormatError, match="no motions given"):
        MotionLibrary.from_motions([], "cpu")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(MotionFormatError, match="no \\*.npz motion files"):
        MotionLibrary.from_files(empty, "cpu")
    bad = tmp_path / "renamed.npz"
    with np.load(tmp_path / "walk.npz") as data:
        arrays = dict(data)
    meta = json.loads(str(arrays.pop("meta")))
    meta["joint_names"][0] = "left_hip_joint"
    np.savez(bad, meta=np.array(json.dumps(meta)), **arrays)
    with pytest.raises(MotionFormatError, match=r"renamed\.npz.*'joint_names' differs"):
        MotionLibrary.from_files([tmp_path / "walk.npz", bad], "cpu")
    with pytest.raises(MotionFormatError, match="at 30.0 fps"):
        MotionLibrary.from_motions([replace(motions[0], fps=30.0)], "cpu")
