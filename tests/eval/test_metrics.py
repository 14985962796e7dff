"""MetricAccumulator against hand-computed values on a tiny synthetic rollout (2 worlds, 3 frames)."""

import numpy as np
import pytest
import torch

from fast_warp import robot
from fast_warp.eval.metrics import FrameSample, MetricAccumulator, combine_segments, summarize

TRACKED = robot.body_indices(robot.TRACKED_BODIES)
UNTRACKED = [b for b in range(30) if b not in TRACKED]


def frame(
    kp_err: float, jp_err: float, vel_err: float, contact, speed, com_cop: float, valid: float
) -> FrameSample:
    """World 0 gets the given errors, world 1 is perfect except a huge untracked-body error."""
    ref = torch.zeros(2, 30, 3)
    pos = ref.clone()
    pos[0, TRACKED, 0] = kp_err  # every tracked body off by kp_err along x
    pos[1, UNTRACKED, 2] = 100.0  # not a tracked body: must not count
    jp = torch.zeros(2, 29)
    jp[0, :] = -jp_err
    v = torch.zeros(2, 3)
    v[0] = torch.tensor([0.0, vel_err, 0.0])
    com = torch.zeros(2, 3)
    com[0] = torch.tensor([com_cop * 0.6, com_cop * 0.8, 0.9])  # z must not count
    return FrameSample(
        body_pos=pos, ref_body_pos=ref, joint_pos=jp, ref_joint_pos=torch.zeros(2, 29),
        root_lin_vel=v, ref_root_lin_vel=torch.zeros(2, 3),
        foot_contact=torch.tensor([contact, [1.0, 1.0]]), foot_speed_xy=torch.tensor([speed, [0.0, 0.0]]),
        com=com, cop=torch.zeros(2, 3), cop_valid=torch.tensor([valid, 1.0]),
    )  # fmt: skip


def test_hand_computed_values_and_failure_cut():
    acc = MetricAccumulator(2)
    acc.update(frame(0.1, 0.2, 0.3, [1.0, 0.0], [0.5, 9.0], 0.1, 1.0))
    acc.end_step(torch.tensor([False, False]), torch.tensor([False, False]))
    acc.update(frame(0.3, 0.4, 0.5, [1.0, 1.0], [0.1, 0.3], 0.3, 0.0))
    acc.end_step(torch.tensor([False, False]), torch.tensor([False, False]))
    # frame 3: world 0 fails (its errors are ignored), world 1 completes
    acc.update(frame(9.0, 9.0, 9.0, [1.0, 1.0], [9.0, 9.0], 9.0, 1.0), active=torch.tensor([False, True]))
    acc.end_step(torch.tensor([True, False]), torch.tensor([False, True]), torch.tensor([4, 0]))
    acc.update(frame(7.0, 7.0, 7.0, [1.0, 1.0], [7.0, 7.0], 7.0, 1.0))  # nobody active any more
    r = acc.result()
    assert r["frames"].tolist() == [2, 3]
    assert r["success"].tolist() == [False, True]
    assert r["reason"].tolist() == [4, 0]
    assert r["mpkpe"][0] == pytest.approx(0.2) and r["mpkpe"][1] == 0.0
    assert r["mpjpe"][0] == pytest.approx(0.3)
    assert r["vel"][0] == pytest.approx(0.4)
    # slip: samples with the foot in contact: 0.5 (frame 1, left), 0.1 and 0.3 (frame 2) -> 0.9 / 3
    assert r["slip"][0] == pytest.approx(0.3)
    # mpd: only frame 1 has a valid CoP -> horizontal distance 0.1
    assert r["mpd"][0] == pytest.approx(0.1) and r["mpd"][1] == 0.0


def test_summary_and_segments():
    per_world = {
        "frames": np.array([10, 30, 5]),
        "success": np.array([True, True, False]),
        **{k: np.array([1.0, 2.0, 4.0]) for k in ("mpkpe", "mpjpe", "vel", "mpd")},
        "slip": np.array([1.0, np.nan, 4.0]),
    }
    m = combine_segments(per_world, np.array([0, 0, 1]), 2)
    assert m["frames"].tolist() == [40, 5] and m["success"].tolist() == [True, False]
    assert m["mpkpe"][0] == pytest.approx((10 * 1 + 30 * 2) / 40)
    assert m["slip"][0] == pytest.approx(1.0)  # the NaN segment has no slip samples
    s = summarize(m, ["a", "b"], np.array([48, 20]), "ours", "set", "train")
    assert s.succ == 50.0 and s.frames_tracked == 45 and s.frames_total == 68
    assert s.mean["mpkpe"] == pytest.approx((1.75 + 4.0) / 2)
    assert s.std["mpkpe"] == pytest.approx(np.std([1.75, 4.0]))
    assert s.per_motion[1]["motion"] == "b" and not s.per_motion[1]["success"]


def test_failure_names_per_motion_and_over_segments():
    from fast_warp.eval.metrics import failure_counts, failure_names
    from fast_warp.kernels.terminations import REASON_BITS

    assert failure_names(0) == ""
    assert failure_names(REASON_BITS["root_pos"] | REASON_BITS["ee_height"]) == "ee_height+root_pos"
    per_world = {
        "frames": np.array([10, 30, 5, 7]),
        "success": np.array([False, True, False, False]),
        **{k: np.ones(4) for k in ("mpkpe", "mpjpe", "vel", "slip", "mpd")},
        "reason": np.array([REASON_BITS["ee_height"], 0, REASON_BITS["root_pos"], 0]),
    }
    m = combine_segments(per_world, np.array([0, 0, 1, 2]), 3)  # motion 0: two segments, one failed
    assert m["reason"].tolist() == [REASON_BITS["ee_height"], REASON_BITS["root_pos"], 0]
    s = summarize(m, ["a", "b", "c"], np.array([48, 20, 9]), "ours", "set", "train")
    assert [r["failure"] for r in s.per_motion] == ["ee_height", "root_pos", "incomplete"]
    assert failure_counts(s) == {"ee_height": 1, "root_pos": 1, "incomplete": 1}
    per_world["success"][:] = True  # tracked to the end: no failure named, whatever the bits say
    ok = summarize(combine_segments(per_world, np.array([0, 0, 1, 2]), 3), ["a", "b", "c"],
                   np.array([48, 20, 9]), "ours", "set", "train")  # fmt: skip
    assert [r["failure"] for r in ok.per_motion] == ["", "", ""] and failure_counts(ok) == {}
