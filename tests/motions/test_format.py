import json
from dataclasses import replace

import numpy as np
import pytest

from fast_warp import robot
from fast_warp.motions.format import ARRAY_FIELDS, SCHEMA_VERSION, MotionFormatError, load_motion


def test_save_load_round_trip(walk_motion, tmp_path):
    path = tmp_path / "sub" / "walk.npz"
    walk_motion.save(path)
    assert [p.name for p in path.parent.iterdir()] == ["walk.npz"]  # no temp file left behind
    back = load_motion(path)
    for name in ARRAY_FIELDS:
        np.testing.assert_array_equal(getattr(back, name), getattr(walk_motion, name))
    assert (back.name, back.source, back.licence, back.fps) == ("walk", "test", "CC0", 50.0)
    assert back.preprocessing == walk_motion.preprocessing
    assert back.duration == pytest.approx((walk_motion.num_frames - 1) / 50.0)


def _write(path, motion, **overrides):
    arrays = {name: getattr(motion, name) for name in ARRAY_FIELDS}
    meta = motion.meta()
    meta.update(overrides.pop("meta", {}))
    arrays.update(overrides)
    arrays = {k: v for k, v in arrays.items() if v is not None}
    np.savez(path, meta=np.array(json.dumps(meta)), **arrays)


def _bad(field, frame, fn):
    def make(m):
        a = getattr(m, field).copy()
        fn(a, frame)
        return {field: a}

    return make


@pytest.mark.parametrize(
    ("overrides", "expected"),
    [
        (
            _bad("body_pos_w", 7, lambda a, t: a.__setitem__((t, 3, 1), np.nan)),
            r"'body_pos_w' is not finite at frame 7",
        ),
        (
            _bad("body_quat_w", 3, lambda a, t: a.__setitem__((t, 5), a[t, 5] * 1.01)),
            r"'body_quat_w'.*frame 3",
        ),
        (_bad("contact", 9, lambda a, t: a.__setitem__((t, 0), 0.5)), r"'contact' is not 0/1 at frame 9"),
        (lambda m: {"joint_pos": m.joint_pos[:, :28]}, r"'joint_pos' has shape \(60, 28\)"),
        (lambda m: {"com_w": m.com_w[:-1]}, r"'com_w' has 59 frames"),
        (lambda m: {"joint_vel": m.joint_vel.astype(np.float64)}, r"'joint_vel' has dtype float64"),
        (lambda m: {"cop_w": None}, r"missing field 'cop_w'"),
        (
            lambda m: {"meta": {"joint_names": list(reversed(robot.JOINT_NAMES))}},
            r"meta 'joint_names' differs",
        ),
        (lambda m: {"meta": {"body_names": list(robot.BODY_NAMES[:-1])}}, r"meta 'body_names' differs"),
        (lambda m: {"meta": {"schema_version": SCHEMA_VERSION + 1}}, r"'schema_version' is 2"),
    ],
)
def test_malformed_files_are_refused_naming_the_field(walk_motion, tmp_path, overrides, expected):
    path = tmp_path / "bad.npz"
    _write(path, walk_motion, **overrides(walk_motion))
    with pytest.raises(MotionFormatError, match=expected) as info:
        load_motion(path)
    assert str(path) in str(info.value)


def test_save_refuses_an_invalid_motion(walk_motion, tmp_path):
    quat = walk_motion.body_quat_w.copy()
    quat[4, 0] = 0.0
    with pytest.raises(MotionFormatError, match="body_quat_w.*frame 4"):
        replace(walk_motion, body_quat_w=quat).save(tmp_path / "x.npz")
    assert not any(tmp_path.iterdir())


def test_not_an_npz(tmp_path):
    path = tmp_path / "junk.npz"
    path.write_text("hello")
    with pytest.raises(MotionFormatError, match="not a readable npz"):
        load_motion(path)


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda m: m.joint_pos.__setitem__((5, 3), 1e30), r"left_knee_joint at 1e\+30 rad at frame 5"),
        (lambda m: m.body_lin_vel_w.__setitem__((8, 0), [100.0, 0, 0]), r"the root at 100 m/s at frame 8"),
        (
            lambda m: m.body_lin_vel_w.__setitem__((4, 20), [0, 0, 40.0]),
            r"'left_wrist_roll_link' at 40 m/s at frame 4",
        ),
    ],
)
def test_finite_but_impossible_motions_are_refused(walk_motion, edit, match):
    import copy

    m = copy.deepcopy(walk_motion)
    edit(m)
    with pytest.raises(MotionFormatError, match=match):
        m.validate()


def test_library_refuses_an_absurd_clip_among_good_ones(walk_motion):
    import copy

    from fast_warp.motions.library import MotionLibrary

    bad = copy.deepcopy(walk_motion)
    bad.name = "absurd"
    bad.joint_pos[10, 0] = 1e30
    with pytest.raises(MotionFormatError, match="motion 'absurd'.*frame 10"):
        MotionLibrary([walk_motion, bad], "cpu")
