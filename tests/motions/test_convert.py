import gzip
import json
import os
import pickle

import numpy as np
import pytest

from fast_warp import robot
from fast_warp.motions.convert import (
    LAFAN_LICENCE,
    TWIST2_LICENCE,
    convert_file,
    export_mjlab_npz,
    write_json,
)
from fast_warp.motions.format import ARRAY_FIELDS, MotionFormatError

from .conftest import external, walking_clip

PELVIS = robot.body_index("pelvis")


def _assert_same_motion(a, b, atol=1e-5):
    for name in ARRAY_FIELDS:
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), atol=atol, err_msg=name)


def _wxyz_to_xyzw(q):
    return np.roll(q, -1, axis=-1)


def test_json_to_motion_to_mjlab_npz_round_trip(tmp_path):
    root_pos, root_quat, joints = walking_clip()
    path = tmp_path / "clip.json"
    path.write_text(
        json.dumps(
            {"root_pos": root_pos.tolist(), "root_quat": root_quat.tolist(), "joint_pos": joints.tolist()}
        )
    )
    from_json = convert_file(path)
    assert from_json.name == "clip" and from_json.num_frames == 60
    np.testing.assert_allclose(from_json.body_pos_w[:, PELVIS], root_pos, atol=1e-6)
    export_mjlab_npz(from_json, tmp_path / "clip_mjlab.npz")
    from_npz = convert_file(tmp_path / "clip_mjlab.npz")
    _assert_same_motion(from_json, from_npz)
    write_json(from_npz, tmp_path / "again.json")
    _assert_same_motion(from_json, convert_file(tmp_path / "again.json"))


def test_mjlab_npz_in_isaac_breadth_first_order_is_remapped(tmp_path, walk_motion):
    order = np.random.default_rng(0).permutation(robot.NUM_BODIES)  # any order, identified by names
    joint_order = np.random.default_rng(1).permutation(robot.NUM_JOINTS)
    np.savez(
        tmp_path / "isaac.npz",
        fps=np.array([50]),
        joint_pos=walk_motion.joint_pos[:, joint_order],
        joint_names=np.array(robot.JOINT_NAMES)[joint_order],
        body_pos_w=walk_motion.body_pos_w[:, order],
        body_quat_w=walk_motion.body_quat_w[:, order],
        body_names=np.array(robot.BODY_NAMES)[order],
    )
    _assert_same_motion(walk_motion, convert_file(tmp_path / "isaac.npz"))
    partial = {k: getattr(walk_motion, k)[:, :20] for k in ("body_pos_w", "body_quat_w")}
    np.savez(tmp_path / "nameless.npz", fps=50, joint_pos=walk_motion.joint_pos, **partial)
    with pytest.raises(MotionFormatError, match="20 bodies and no 'body_names'"):
        convert_file(tmp_path / "nameless.npz")


def test_lafan_csv_gz_xyzw_at_30_fps(tmp_path):
    root_pos, root_quat, joints = walking_clip(31, fps=30.0)
    path = tmp_path / "dance.csv.gz"
    with gzip.open(path, "wt") as f:
        np.savetxt(f, np.concatenate([root_pos, _wxyz_to_xyzw(root_quat), joints], 1), delimiter=",")
    m = convert_file(path)
    assert m.name == "dance" and m.num_frames == 51 and m.fps_origin == 30.0 and m.licence == LAFAN_LICENCE
    np.testing.assert_allclose(m.body_quat_w[0, PELVIS], root_quat[0], atol=1e-6)
    np.testing.assert_allclose(m.body_quat_w[-1, PELVIS], root_quat[-1], atol=1e-6)
    (tmp_path / "short.csv").write_text("1,2,3\n")
    with pytest.raises(MotionFormatError, match="3 columns"):
        convert_file(tmp_path / "short.csv")


def test_gmt_23_dof_pickle_maps_by_name_and_normalises_quaternions(tmp_path):
    root_pos, root_quat, joints = walking_clip(40, fps=30.0)
    gmt = [robot.JOINT_NAMES.index(n) for n in robot.JOINT_NAMES if "wrist" not in n]
    clip = {
        "fps": 30.0,
        "root_pos": root_pos,
        "root_rot": 3.0 * _wxyz_to_xyzw(root_quat),
        "dof_pos": joints[:, gmt],
    }
    path = tmp_path / "gmt.pkl"
    path.write_bytes(pickle.dumps(clip))
    m = convert_file(path)
    wrists = [i for i, n in enumerate(robot.JOINT_NAMES) if "wrist" in n]
    np.testing.assert_allclose(
        m.joint_pos[:, wrists], np.tile(robot.DEFAULT_JOINT_POS[wrists], (m.num_frames, 1)), atol=1e-6
    )
    np.testing.assert_allclose(m.joint_pos[0, gmt], joints[0, gmt], atol=1e-6)
    np.testing.assert_allclose(m.body_quat_w[0, PELVIS], root_quat[0], atol=1e-6)
    assert any("23-DoF" in s for s in m.preprocessing)
    clip["dof_pos"] = joints[:, :20]
    path.write_bytes(pickle.dumps(clip))
    with pytest.raises(MotionFormatError, match="'dof_pos' has 20 columns"):
        convert_file(path)


class _Hostile:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


def test_hostile_pickle_is_refused_and_nothing_runs(tmp_path):
    marker = tmp_path / "pwned"
    path = tmp_path / "evil.pkl"
    path.write_bytes(pickle.dumps({"fps": 30.0, "root_pos": _Hostile(marker)}))
    with pytest.raises(MotionFormatError, match=r"refusing to load (posix|os)\.system"):
        convert_file(path)
    assert not marker.exists()


def _pickle_clip(tmp_path, root_pos, name="walk.pkl", root_rot=None):
    n = len(root_pos)
    root_rot = np.tile([0, 0, 0, 1.0], (n, 1)) if root_rot is None else root_rot
    clip = {"fps": 30.0, "root_pos": root_pos, "root_rot": root_rot,
            "dof_pos": np.tile(robot.DEFAULT_JOINT_POS, (n, 1))}  # fmt: skip
    path = tmp_path / name
    path.write_bytes(pickle.dumps(clip))
    return path


def test_corrupt_leading_and_trailing_frames_are_trimmed_inner_jumps_refused(tmp_path):
    root_pos = walking_clip(30, fps=30.0)[0]
    root_pos[0] += [3.0, 1.0, 1.0]
    root_pos[1] += [1.6, 0.0, 0.0]
    root_pos[-1] += [0.0, 2.0, 0.0]
    m = convert_file(_pickle_clip(tmp_path, root_pos))
    assert m.preprocessing[:2] == [
        "trimmed 2 leading corrupt frame(s) (root jump > 0.50 m/frame or turn > 10 rad/s)",
        "trimmed 1 trailing corrupt frame(s) (root jump > 0.50 m/frame or turn > 10 rad/s)",
    ]
    np.testing.assert_allclose(m.body_pos_w[0, PELVIS], root_pos[2], atol=1e-6)
    root_pos = walking_clip(30, fps=30.0)[0]
    root_pos[15:] += [0.0, 0.0, 1.0]
    with pytest.raises(MotionFormatError, match="between frames 14 and 15"):
        convert_file(_pickle_clip(tmp_path, root_pos, "jump.pkl"))


def _yaw_xyzw(yaw: np.ndarray) -> np.ndarray:
    return np.stack([np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2), np.cos(yaw / 2)], axis=1)


def test_fast_turning_end_frame_is_trimmed_but_inner_spins_kept(tmp_path):
    root_pos = walking_clip(40, fps=30.0)[0]
    yaw = np.zeros(40)
    yaw[0] = 0.6  # 0.6 rad in one frame at 30 fps = 18 rad/s: a corrupt first frame
    m = convert_file(_pickle_clip(tmp_path, root_pos, root_rot=_yaw_xyzw(yaw)))
    assert m.preprocessing[0].startswith("trimmed 1 leading corrupt frame(s)")
    yaw = np.zeros(40)
    yaw[20:] = np.linspace(0.0, 6.0, 20)  # a real 9 rad/s spin in the middle of the clip
    yaw[20:22] += 0.4  # and one 12+ rad/s step inside: not an edge, so kept
    m = convert_file(_pickle_clip(tmp_path, root_pos, "spin.pkl", _yaw_xyzw(yaw)))
    assert not any("trimmed" in p for p in m.preprocessing)


def test_real_twist2_walk_001_drops_its_fast_turning_first_frame():
    m = convert_file(external("twist2/motions/0807_yanjie_walk_001.pkl"))
    assert m.preprocessing[0].startswith("trimmed 1 leading corrupt frame(s)")
    ang = np.linalg.norm(m.body_ang_vel_w[:, PELVIS], axis=1)
    assert ang.max() < 8.0  # the raw first frame turns at 16 rad/s


def test_real_twist2_walk_004_drops_its_corrupt_start():
    m = convert_file(external("twist2/motions/0807_yanjie_walk_004.pkl"))
    assert m.preprocessing[0].startswith("trimmed 2 leading corrupt frame(s)")
    assert m.licence == TWIST2_LICENCE and 29.0 < m.fps_origin < 30.5
    speed = np.linalg.norm(m.body_lin_vel_w[:, PELVIS], axis=1)
    assert speed.max() < 3.0  # no teleport left
    assert 0.2 < m.contact.mean() < 1.0


def test_real_lafan1_dance_first_10_s():
    m = convert_file(external("unitree_mimic_dance1_subject2/dance1_subject2.csv.gz"), max_seconds=10.0)
    assert m.num_frames == 501 and m.licence == LAFAN_LICENCE
    pelvis_height = m.body_pos_w[:, PELVIS, 2]
    assert 0.5 < pelvis_height.mean() < 1.0
    feet = m.body_pos_w[:, [robot.body_index(b) for b in robot.FEET_BODIES], 2]
    assert feet.min() > -0.05  # the retarget keeps the feet at the ground
