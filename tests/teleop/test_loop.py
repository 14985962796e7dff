"""A publisher and a tracker on 127.0.0.1 with injected faults, a publisher outage and a restart."""

import io
import os
import socket
import threading
import time

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from fast_warp import robot
from fast_warp.teleop.publisher import FaultConfig, Publisher, PublisherConfig
from fast_warp.teleop.reference import SAFE_ROOT_HEIGHT
from fast_warp.teleop.source import MotionSource
from fast_warp.teleop.states import State, StateConfig
from fast_warp.teleop.tracker import Tracker, TrackerConfig

FAULTS = FaultConfig(drop=0.06, duplicate=0.06, reorder=0.06, garbage=0.15, jitter_s=0.004, seed=7)


def _fds() -> int:
    return len(os.listdir("/proc/self/fd"))


def _publish(endpoint: str, frames: int, faults: FaultConfig | None = None):
    cfg = PublisherConfig(
        endpoint=endpoint, max_frames=frames, wait_subscriber_s=10.0, faults=faults or FaultConfig()
    )
    with Publisher(MotionSource.from_spec("walk_in_place", loop=True), cfg) as pub:
        return pub.run()


def _wait_for(pred, timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.01)
    return False


@pytest.fixture(scope="module")
def session(small_policy):
    """Faulty stream of 150 frames → silence → clean restart of 50 frames, one tracker throughout."""
    _, _, policy = small_policy
    with socket.socket() as s:  # a free port: other test sessions share this host
        s.bind(("127.0.0.1", 0))
        ep = f"tcp://127.0.0.1:{s.getsockname()[1]}"
    threads, fds = threading.active_count(), _fds()
    states = StateConfig(stale_timeout_s=0.3, safe_blend_s=0.3, recover_blend_s=0.3)
    log = io.StringIO()
    tracker = Tracker(
        policy, TrackerConfig(endpoint=ep, states=states, status_interval_s=0.5, record=True), log
    )
    stop = threading.Event()
    loop = threading.Thread(target=tracker.run, args=(stop,))
    loop.start()
    try:
        first = _publish(ep, 150, FAULTS)
        assert _wait_for(lambda: tracker.state is State.SAFE_STAND, 3.0)
        # The loop thread flips the state before it composes that tick's reference: read it a few
        # 50 Hz ticks later (nothing is published meanwhile, so the tracker stays in SAFE_STAND).
        time.sleep(0.08)
        assert tracker.state is State.SAFE_STAND
        at_stand = tracker.composer.current
        stand_counts = tracker.stats.summary()
        second = _publish(ep, 50)
        assert _wait_for(lambda: tracker.stats.received >= stand_counts["received"] + 50, 2.0)
        time.sleep(0.1)
    finally:
        stop.set()
        loop.join(timeout=5)
        tracker.close()
    return dict(tracker=tracker, first=first, second=second, at_stand=at_stand, stand=stand_counts,
                log=log.getvalue(), threads=threads, fds=fds, loop=loop)  # fmt: skip


def test_counters_match_injected_faults(session):
    first, stand = session["first"], session["stand"]
    assert (
        len(first.dropped) and len(first.duplicated) and len(first.reordered) and sum(first.garbage.values())
    )
    assert stand["streams"] == 1
    assert stand["gaps"] == len(first.dropped) + len(first.reordered)
    assert stand["duplicates"] == len(first.duplicated)
    assert stand["out_of_order"] == len(first.reordered)
    assert stand["received"] == first.produced - len(first.dropped) - len(first.reordered)  # late = discarded
    assert {k: v for k, v in stand["malformed"].items() if k != "type"} == first.garbage
    s = session["tracker"].stats
    assert (
        s.streams == 2 and s.received == stand["received"] + 50 and s.gaps == stand["gaps"]
    )  # clean restart


def test_state_machine_path(session):
    tr = [(a, b) for _, a, b in session["tracker"].stats.transitions]
    assert tr[0] == ("WAITING", "RECOVERING") and tr[1] == ("RECOVERING", "TRACKING")
    assert ("TRACKING", "HOLDING") in tr and ("HOLDING", "TRACKING") in tr  # drops and late frames
    stand = tr.index(("STALE", "SAFE_STAND"))
    assert tr[stand - 1] == ("HOLDING", "STALE")
    assert tr[stand + 1 : stand + 3] == [("SAFE_STAND", "RECOVERING"), ("RECOVERING", "TRACKING")]
    times = {(a, b): t for t, a, b in session["tracker"].stats.transitions}
    assert 0.3 <= times[("STALE", "SAFE_STAND")] - times[("HOLDING", "STALE")] < 0.45  # the safe blend


def test_safe_stand_reference_is_the_default_stance(session):
    ref = session["at_stand"]
    np.testing.assert_allclose(ref.joint_pos, robot.DEFAULT_JOINT_POS)
    assert ref.pose.root_pos[2] == pytest.approx(SAFE_ROOT_HEIGHT)
    assert not ref.joint_vel.any() and not ref.body_lin_vel_w.any()


def test_runs_in_real_time_and_reports(session):
    s = session["tracker"].stats
    assert s.state_ticks["TRACKING"] > 100 and s.bad_actions == 0
    assert s.ticks == sum(s.state_ticks.values())
    assert np.percentile(s.rx_to_action_ms, 50) < 10.0  # acted on soon after arrival (loaded CI host)
    assert len(s.rx_to_action_ms) == s.received - s.superseded  # every used frame acted on once
    lines = session["log"].splitlines()
    assert len(lines) >= 6 and "rx→act" in lines[-1] and "err q" in lines[-1]


def test_sockets_and_threads_released(session):
    assert not session["loop"].is_alive()
    assert threading.active_count() == session["threads"]
    assert _fds() <= session["fds"]


def test_onnx_actions_equal_torch(session, small_policy):
    actor = small_policy[0]
    obs, act = (np.stack(x) for x in zip(*session["tracker"].records, strict=True))
    assert obs.shape[0] > 200 and np.isfinite(obs).all()
    with torch.no_grad():
        ref = actor(TensorDict({"policy": torch.from_numpy(obs)}, [obs.shape[0]])).numpy()
    np.testing.assert_allclose(act, ref, atol=1e-5, rtol=0)
