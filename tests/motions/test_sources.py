"""Real motion sources: G1 CSVs in either quaternion order, ASAP joblib dumps, Git LFS pointers, batch CLI."""

import io
import os
import pickle
import struct
import sys
import types

import numpy as np
import pytest

from fast_warp import robot
from fast_warp.motions.__main__ import main as motions_cli
from fast_warp.motions.convert import ConvertConfig, convert_file, read_clip, trim_corrupt_frames
from fast_warp.motions.format import MotionFormatError, load_motion
from fast_warp.motions.safe_pickle import safe_load

from .conftest import shared_motions, walking_clip, write_g1_csv

PELVIS = robot.body_index("pelvis")
GMT_23 = [robot.JOINT_NAMES.index(n) for n in robot.JOINT_NAMES if "wrist" not in n]


def _facing_minus_y(n=60, fps=60.0):
    """A walking clip turned to face −y (yaw −90°), like G1 Moves' captures."""
    pos, quat, joints = walking_clip(n, fps)
    yaw = -np.pi / 2 + 0.1 * np.sin(np.arange(n) / fps)
    quat = np.stack([np.cos(yaw / 2), 0 * yaw, 0 * yaw, np.sin(yaw / 2)], 1)
    return pos, quat, joints


@pytest.mark.parametrize("order,source", [("xyzw", "g1moves"), ("wxyz", "kimodo")])
def test_g1_csv_in_its_declared_quaternion_order(tmp_path, order, source):
    pos, quat, joints = _facing_minus_y()
    path = write_g1_csv(tmp_path / "clip.csv.gz", pos, quat, joints, order=order, gz=True)
    m = convert_file(path, source=source)
    np.testing.assert_allclose(m.body_quat_w[0, PELVIS], quat[0], atol=1e-5)
    fps = 60.0 if source == "g1moves" else 30.0
    assert m.fps_origin == fps and m.num_frames == int(59 / fps * 50) + 1
    assert ("G1 Moves" in m.licence) == (source == "g1moves")
    other = "wxyz" if order == "xyzw" else "xyzw"
    with pytest.raises(MotionFormatError, match=f"order looks wrong \\(try --quat-order {order}\\)"):
        convert_file(path, source=source, quat_order=other)


def test_csv_with_non_unit_quaternions_is_refused(tmp_path):
    pos, quat, joints = walking_clip(40)
    quat = quat.copy()
    quat[7] *= 1.5
    path = write_g1_csv(tmp_path / "clip.csv", pos, quat, joints)
    with pytest.raises(MotionFormatError, match="not unit at frame 7"):
        convert_file(path)


def test_turn_rate_is_measured_on_unit_quaternions():
    """Stored with 4-5 digits, quaternions are not unit; the old turn rate read that as a 10+ rad/s spin."""
    from fast_warp.motions.convert import RawClip

    pos, quat, joints = walking_clip(60, 30.0)
    scaled = quat * (1.0 + 2e-3 * np.tile([1, -1], 30))[:, None]  # norms alternate 1.002 / 0.998
    clip = RawClip("c", pos, scaled, joints, 30.0)
    assert trim_corrupt_frames(clip, ConvertConfig()) is clip  # nothing trimmed


class _Wrapper:  # pickled under joblib's name: joblib.numpy_pickle.NumpyArrayWrapper
    pass


_Wrapper.__module__, _Wrapper.__qualname__ = "joblib.numpy_pickle", "NumpyArrayWrapper"


def _joblib_bytes(clip: dict, protocol: int = 4) -> bytes:
    """A joblib.dump-format stream written without joblib: each array's NumpyArrayWrapper header is
    pickled, then (outside the pickle frames) a padding-length byte and the array's raw bytes."""
    out = io.BytesIO()
    arrays: dict[int, np.ndarray] = {}

    def wrap(a: np.ndarray) -> _Wrapper:
        w = _Wrapper.__new__(_Wrapper)
        w.__dict__.update(subclass=np.ndarray, shape=a.shape, order="C", dtype=a.dtype, allow_mmap=True,
                          numpy_array_alignment_bytes=16)  # fmt: skip
        arrays[id(w)] = np.ascontiguousarray(a)
        return w

    body = {k: wrap(v) if isinstance(v, np.ndarray) else v for k, v in clip.items()}
    pickler = pickle._Pickler(out, protocol)  # type: ignore[attr-defined]  (pure Python: save is hookable)
    plain_save = pickler.save

    def save(obj, save_persistent_id=True):
        plain_save(obj, save_persistent_id)
        if isinstance(obj, _Wrapper):
            pickler.framer.commit_frame(force=True)
            out.write(struct.pack("B", 0) + arrays[id(obj)].tobytes())

    pickler.save = save
    # The pickler looks the class up by name; a stand-in module serves it while dumping only.
    fake_joblib, fake_np_pickle = types.ModuleType("joblib"), types.ModuleType("joblib.numpy_pickle")
    fake_np_pickle.NumpyArrayWrapper = _Wrapper
    saved = {k: sys.modules.get(k) for k in ("joblib", "joblib.numpy_pickle")}
    sys.modules.update({"joblib": fake_joblib, "joblib.numpy_pickle": fake_np_pickle})
    try:
        pickler.dump({"clip": body})
    finally:
        for k, v in saved.items():
            if v is None:
                sys.modules.pop(k, None)
            else:
                sys.modules[k] = v
    return out.getvalue()


def test_asap_joblib_dump_converts_23_to_29_dof(tmp_path):
    pos, quat, joints = walking_clip(40, 30.0)
    raw = _joblib_bytes({
        "root_trans_offset": pos.astype(np.float32), "root_rot": np.roll(quat, -1, 1).astype(np.float32),
        "dof": joints[:, GMT_23].astype(np.float32), "fps": 30,
    })  # fmt: skip
    path = tmp_path / "asap.pkl"
    path.write_bytes(raw)
    m = convert_file(path, source="asap")
    np.testing.assert_allclose(m.joint_pos[0, GMT_23], joints[0, GMT_23], atol=1e-5)
    wrists = [i for i, n in enumerate(robot.JOINT_NAMES) if "wrist" in n]
    np.testing.assert_allclose(
        m.joint_pos[:, wrists], robot.DEFAULT_JOINT_POS[wrists][None].repeat(m.num_frames, 0)
    )
    assert "ASAP" in m.source and m.licence.startswith("MIT")


def test_hostile_joblib_files_are_refused(tmp_path):
    class Boom:
        def __reduce__(self):
            return (os.system, (f"touch {tmp_path / 'pwned'}",))

    path = tmp_path / "evil.pkl"
    path.write_bytes(pickle.dumps({"joblib.numpy_pickle NumpyArrayWrapper": Boom()}))
    with pytest.raises(MotionFormatError, match="refusing to load"):
        convert_file(path)
    # an object-dtype array in a joblib stream would be a nested, unrestricted pickle: refused
    obj = _joblib_bytes({"a": np.array([1, 2], dtype=np.int64)}).replace(b"i8", b"O8", 1)
    path.write_bytes(obj)
    with pytest.raises(MotionFormatError):
        convert_file(path)
    assert not (tmp_path / "pwned").exists()


def test_protocol_5_pickles_load(tmp_path):
    pos, quat, joints = walking_clip(30)
    clip = {"fps": 50.0, "root_pos": pos, "root_rot": np.roll(quat, -1, 1), "dof_pos": joints}
    path = tmp_path / "p5.pkl"
    path.write_bytes(pickle.dumps(clip, protocol=5))
    assert convert_file(path).num_frames == 30


def test_lfs_pointer_is_named(tmp_path):
    path = tmp_path / "clip.csv"
    path.write_text("version https://git-lfs.github.com/spec/v1\noid sha256:abc\nsize 123\n")
    with pytest.raises(MotionFormatError, match="Git LFS pointer"):
        convert_file(path)


@pytest.mark.parametrize("fps", [0, -5, float("nan"), "fast", None])
def test_bad_fps_and_tiny_clips_are_refused(tmp_path, fps):
    pos, quat, joints = walking_clip(10)
    clip = {"fps": fps, "root_pos": pos, "root_rot": np.roll(quat, -1, 1), "dof_pos": joints}
    path = tmp_path / "c.pkl"
    path.write_bytes(pickle.dumps(clip))
    with pytest.raises(MotionFormatError, match="fps"):
        convert_file(path)


@pytest.mark.parametrize("frames", [0, 1])
def test_zero_and_one_frame_clips_are_refused(tmp_path, frames):
    pos, quat, joints = walking_clip(10)
    path = write_g1_csv(tmp_path / "c.csv", pos[:frames], quat[:frames], joints[:frames])
    if frames == 0:
        path.write_text("")
    with pytest.raises(MotionFormatError):
        convert_file(path)


def test_frame_cap_refuses_before_allocating(tmp_path):
    pos, quat, joints = walking_clip(20)
    clip = {"fps": 0.001, "root_pos": pos, "root_rot": np.roll(quat, -1, 1), "dof_pos": joints}
    path = tmp_path / "slow.pkl"
    path.write_bytes(pickle.dumps(clip))
    cfg = ConvertConfig(min_fps=1e-4)
    with pytest.raises(MotionFormatError, match="exceed the cap"):
        read_clip(path, cfg=cfg)


def test_floor_penetration_warns(tmp_path):
    from fast_warp.motions.annotate import MotionWarning

    pos, quat, joints = walking_clip(30)
    pos = pos.copy()
    pos[:, 2] -= 0.1
    with pytest.warns(MotionWarning, match="below the floor"):
        from fast_warp.motions.annotate import annotate

        annotate(pos, quat, joints, 50.0, name="sunk")


def test_cli_batch_skips_bad_files_and_refuses_collisions(tmp_path, capsys):
    pos, quat, joints = walking_clip(30)
    good = write_g1_csv(tmp_path / "good.csv", pos, quat, joints)
    bad = tmp_path / "bad.csv"
    bad.write_text("1,2,3\n")
    out = tmp_path / "out"
    assert motions_cli(["convert", str(bad), str(good), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "1 of 2 file(s) failed" in err and str(bad) in err
    target = out / "good.npz"
    assert load_motion(target).num_frames == 49  # the good file still converted (30 -> 50 fps)
    assert oct(target.stat().st_mode & 0o777) == oct(0o666 & ~_umask())
    (tmp_path / "b").mkdir()
    other = write_g1_csv(tmp_path / "b" / "good.csv", pos, quat, joints)
    assert motions_cli(["convert", str(good), str(other), "--out", str(out)]) == 2
    assert "same file" in capsys.readouterr().err


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def test_real_sources_convert():
    root = shared_motions()
    checks = [
        (root / "g1moves" / "B_BowKarate.csv.gz", "g1moves"),
        (root / "kimodo_synthetic" / "output_walk.csv", "kimodo"),
        (sorted((root / "asap_video").glob("*.pkl"))[0], "asap"),
    ]
    for path, source in checks:
        m = convert_file(path, source=source)
        assert m.num_frames > 50 and m.fps == 50.0
    # the real ASAP file through the restricted joblib reader: arrays, no code
    data = safe_load(checks[2][0])
    (clip,) = data.values()
    assert clip["dof"].shape[1] == 23 and clip["fps"] == 30


def test_gmt_clips_are_not_trimmed():
    """7 of GMT's 8 clips lost 10 frames to the un-normalised turn rate."""
    gmt = shared_motions().parent / "external"
    clips = sorted(gmt.glob("**/gmt*/**/*.pkl")) or pytest.skip("no GMT clips in ../shared/external")
    for path in clips:
        assert not any("trimmed" in s for s in convert_file(path).preprocessing), path


def test_npz_bombs_are_refused_before_decompressing(tmp_path, walk_motion):
    """A few-kB npz of zeros that would expand to gigabytes: refused from its headers alone."""
    import zipfile

    from fast_warp.motions.format import MAX_FRAMES, load_motion

    walk_motion.save(tmp_path / "ok.npz")
    src = zipfile.ZipFile(tmp_path / "ok.npz")
    with zipfile.ZipFile(tmp_path / "bomb.npz", "w", zipfile.ZIP_DEFLATED) as z:
        for info in src.infolist():
            if info.filename == "joint_pos.npy":
                big = np.lib.format.open_memmap(tmp_path / "big.npy", mode="w+", dtype=np.float32,
                                                shape=(MAX_FRAMES + 1, 29))  # fmt: skip
                del big
                z.write(tmp_path / "big.npy", "joint_pos.npy")
            else:
                z.writestr(info, src.read(info.filename))
    assert (tmp_path / "bomb.npz").stat().st_size < 2_000_000
    with pytest.raises(MotionFormatError, match="exceeds the cap"):
        load_motion(tmp_path / "bomb.npz")
