"""Hostile and broken streams: implausible frames, corrupted sequence numbers, two publishers, floods."""

import io
import threading
import time
from dataclasses import replace

import numpy as np
import pytest
import zmq

from fast_warp import robot
from fast_warp.teleop.plausibility import joint_range
from fast_warp.teleop.schema import Frame, encode
from fast_warp.teleop.tracker import Tracker, TrackerConfig

STAND = Frame(
    root_pos=np.array([0.0, 0.0, 0.76], np.float32),
    root_quat=np.array([1.0, 0.0, 0.0, 0.0], np.float32),
    joint_pos=robot.DEFAULT_JOINT_POS.astype(np.float32),
)
DT_NS = 20_000_000


@pytest.fixture
def tracker(small_policy, endpoint):
    log = io.StringIO()
    with Tracker(small_policy[2], TrackerConfig(endpoint=endpoint, status_interval_s=0), log) as t:
        t.log = log
        yield t


def _frame(seq: int, stream: int = 7, **kw) -> bytes:
    return encode(replace(STAND, seq=seq, timestamp_ns=(seq % 2**32) * DT_NS, stream_id=stream, **kw))


def _feed(t: Tracker, msgs, start_ns: int = 10**12) -> None:
    for i, m in enumerate(msgs):
        t._on_message(m, start_ns + i * DT_NS)


def test_impossible_frames_are_rejected_and_near_limit_joints_clamped(tracker):
    lo, hi = joint_range()
    _feed(tracker, [_frame(0)])
    bad = [
        _frame(1, joint_pos=np.full(29, 100.0, np.float32)),  # every joint at 100 rad
        _frame(2, root_pos=np.array([1e6, 0.0, 0.76], np.float32)),  # 1000 km away
        _frame(3, root_pos=np.array([5.0, 0.0, 0.76], np.float32)),  # 5 m in 60 ms
    ]
    _feed(tracker, bad)
    s = tracker.stats
    assert s.rejected == {"joint_limits": 1, "root_range": 1, "root_jump": 1}
    assert s.received == 1 and s.gaps == 0 and tracker._last_frame.seq == 0
    q = STAND.joint_pos.copy()
    q[0] = hi[0] + 0.05  # within the margin: clamped onto the range
    _feed(tracker, [_frame(4, joint_pos=q)])
    assert s.received == 2 and tracker._pending.joint_pos[0] == pytest.approx(hi[0])


def test_seq_near_wrap_does_not_block_the_stream(tracker):
    _feed(tracker, [_frame(0), _frame(1), _frame(2**64 - 1), _frame(2), _frame(3)])
    s = tracker.stats
    assert s.received == 4 and s.out_of_order == 1 and s.gaps == 0  # 2^64−1 reads as one behind 0..1
    _feed(tracker, [_frame(2**40), _frame(4), _frame(5)])  # a corrupted far-ahead seq
    assert s.seq_jumps == 1 and s.received == 6 and s.gaps == 0
    _feed(tracker, [_frame(2**62), _frame(2**62 + 1), _frame(2**62 + 2), _frame(2**62 + 3)])
    assert s.seq_jumps == 2 and s.seq_resyncs == 1 and s.received == 9  # restarted counter: followed
    _feed(tracker, [_frame(2**64 - 3), _frame(2**64 - 2), _frame(2**64 - 1), _frame(0), _frame(1)])
    assert s.seq_resyncs == 2 and s.received == 13 and s.out_of_order == 1 and s.gaps == 0  # uint64 wrap


def test_second_publisher_is_ignored_and_reported(tracker):
    _feed(tracker, [_frame(i, stream=1) if i % 2 else _frame(i, stream=2) for i in range(40)])
    s = tracker.stats
    assert s.streams == 1 and s.foreign == 20 and s.received == 20
    assert "two publishers" in tracker.log.getvalue() and tracker.log.getvalue().count("ignoring") == 1
    _feed(tracker, [_frame(0, stream=3)], start_ns=10**13)  # the first one went silent: a restart
    assert s.streams == 2 and tracker._stream_id == 3


def test_actions_and_pd_targets_are_clamped(tracker, monkeypatch):
    lo, hi = joint_range()
    monkeypatch.setattr(tracker.policy, "act", lambda obs: np.full(29, 1e6, np.float32))
    targets = []
    monkeypatch.setattr(tracker.world, "step", lambda target: targets.append(target.copy()))
    tracker._tick(time.monotonic_ns())
    assert tracker.stats.clamped_actions == 1
    np.testing.assert_allclose(targets[0], hi)
    assert np.all(
        tracker.last_action * tracker.policy.action_scale + tracker.policy.default_joint_pos <= hi + 1e-9
    )


def test_flood_keeps_the_control_loop_ticking(small_policy, endpoint):
    """A publisher at full speed (tens of kHz): ticks keep their 50 Hz, the state stays supervised."""
    ctx = zmq.Context()
    pub = ctx.socket(zmq.PUB)
    pub.bind(endpoint)
    stop, sent = threading.Event(), [0]

    def flood():
        t0 = time.monotonic_ns()
        while not stop.is_set():
            now = time.monotonic_ns()
            pub.send(encode(replace(STAND, seq=sent[0], timestamp_ns=now, stream_id=9)))
            sent[0] += 1
            if sent[0] % 64 == 0 and (now - t0) / 1e9 * 3000 < sent[0]:
                time.sleep(0.001)  # about 3 kHz: the rate that stopped the loop before

    thread = threading.Thread(target=flood)
    thread.start()
    try:
        cfg = TrackerConfig(endpoint=endpoint, duration_s=2.0, status_interval_s=0)
        with Tracker(small_policy[2], cfg, io.StringIO()) as tracker:
            stats = tracker.run()
    finally:
        stop.set()
        thread.join()
        pub.close(linger=0)
        ctx.term()
    assert sent[0] > 3000 and stats.received > 1000
    assert stats.ticks >= 60  # 100 on an idle host; before the fix: none while the flood lasted
    assert stats.superseded > 900  # the frames a tick could not use are counted, not annotated
    assert stats.state_ticks["TRACKING"] > stats.ticks // 2
