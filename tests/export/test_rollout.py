from __future__ import annotations

import numpy as np
import pytest

from fast_warp import robot
from fast_warp.export.rollout import Rollout, RolloutError, is_rollout_file, load_rollout_or_motion
from fast_warp.motions.format import Motion

from .conftest import make_rollout


def _copy(r: Rollout, **changes) -> dict:
    fields = {
        n: getattr(r, n) for n in ("fps", "body_pos_w", "body_quat_w", "qpos", "com_w", "cop_w", "contact")
    }
    fields.update(changes)
    return fields


def test_save_load_round_trip(rollout, tmp_path):
    path = tmp_path / "sub" / "r.npz"
    rollout.save(path)
    assert sorted(p.name for p in path.parent.iterdir()) == ["r.npz"]  # no temp file left behind
    assert is_rollout_file(path)
    back = Rollout.load(path)
    assert back.fps == rollout.fps and back.names == rollout.names and back.has_reference
    for name in (
        "body_pos_w",
        "body_quat_w",
        "qpos",
        "ref_body_pos_w",
        "ref_qpos",
        "com_w",
        "cop_w",
        "contact",
    ):
        np.testing.assert_array_equal(getattr(back, name), getattr(rollout, name), err_msg=name)
        assert getattr(back, name).dtype == np.float32
    minimal = Rollout(**{k: v for k, v in _copy(rollout).items() if k not in ("com_w", "cop_w", "contact")})
    minimal.save(path)
    back = load_rollout_or_motion(path)
    assert back.com_w is None and back.contact is None and not back.has_reference


def test_select(rollout):
    sub = rollout.select([1])
    assert sub.num_worlds == 1 and sub.names == ["clip_1"]
    np.testing.assert_array_equal(sub.ref_qpos[0], rollout.ref_qpos[1])
    with pytest.raises(RolloutError, match="out of range"):
        rollout.select([2])


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"body_pos_w": np.zeros((1, 0, 30, 3))}, "'body_pos_w' is empty"),
        ({"body_pos_w": np.zeros((2, 12, 29, 3))}, r"'body_pos_w' has shape \(2, 12, 29, 3\)"),
        ({"qpos": np.zeros((2, 11, 36))}, r"'qpos' has \(W, T\) = \(2, 11\)"),
        ({"com_w": np.full((2, 12, 3), np.nan)}, "'com_w' is not finite at world 0, frame 0"),
        ({"contact": np.full((2, 12, 2), 2.0)}, "'contact' has values outside"),
        ({"fps": 0.0}, "fps must be a positive"),
        ({"qpos": None}, "'qpos' is required"),
        ({"ref_qpos": np.zeros((2, 12, 36))}, "reference fields must be given together"),
    ],
)
def test_validation_names_the_field(rollout, change, match):
    with pytest.raises(RolloutError, match=match):
        Rollout(**_copy(rollout, **change))


def test_nan_and_bad_quaternion_after_construction(rollout):
    r = make_rollout(num_worlds=1, num_frames=4, reference=False)
    r.body_pos_w[0, 3, 5, 1] = np.nan
    with pytest.raises(RolloutError, match="'body_pos_w' is not finite at world 0, frame 3"):
        r.validate()
    r = make_rollout(num_worlds=1, num_frames=4, reference=False)
    r.body_quat_w[0, 2, 4] *= 1.1
    with pytest.raises(
        RolloutError, match=f"non-unit quaternion at world 0, frame 2 .*{robot.BODY_NAMES[4]}"
    ):
        r.validate()


def _motion_from(r: Rollout) -> Motion:
    T = r.num_frames
    z = np.zeros((T, robot.NUM_BODIES, 3), np.float32)
    return Motion(
        name="walk",
        joint_pos=r.qpos[0, :, 7:].copy(),
        joint_vel=np.zeros((T, robot.NUM_JOINTS), np.float32),
        body_pos_w=r.body_pos_w[0].copy(),
        body_quat_w=r.body_quat_w[0].copy(),
        body_lin_vel_w=z,
        body_ang_vel_w=z.copy(),
        com_w=r.com_w[0].copy(),
        cop_w=r.cop_w[0].copy(),
        contact=r.contact[0].copy(),
    )


def test_from_motion_and_motion_file(rollout, tmp_path):
    motion = _motion_from(rollout)
    r = Rollout.from_motion(motion)
    assert r.num_worlds == 1 and r.names == ["walk"] and not r.has_reference
    np.testing.assert_allclose(r.qpos[0], rollout.qpos[0], atol=1e-6)  # root = pelvis pose for the G1
    path = tmp_path / "walk.npz"
    motion.save(path)
    assert not is_rollout_file(path)
    np.testing.assert_array_equal(load_rollout_or_motion(path).body_pos_w, r.body_pos_w)
