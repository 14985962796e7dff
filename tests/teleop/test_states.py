from fast_warp.teleop.states import State, StateConfig, StateMachine

MS = 1_000_000


def _run(machine, events):
    """events: list of (time ms, fresh, new_stream); the last frame time follows the fresh ticks."""
    last, out = None, []
    for t, fresh, new in events:
        if fresh:
            last = t * MS
        out.append(machine.update(t * MS, fresh, last, new))
    return out


def test_full_cycle():
    m = StateMachine(StateConfig(stale_timeout_s=0.1, safe_blend_s=0.1, recover_blend_s=0.06))
    ev = [(0, False, False), (20, True, True)]  # WAITING, then the first frame opens a stream
    ev += [(t, True, False) for t in range(40, 120, 20)]  # RECOVERING (60 ms) → TRACKING
    ev += [(120, False, False), (140, True, False)]  # one dropped frame: HOLDING → TRACKING
    ev += [(t, False, False) for t in range(160, 420, 20)]  # silence: HOLDING → STALE → SAFE_STAND
    ev += [(t, True, t == 420) for t in range(420, 520, 20)]  # restart: RECOVERING → TRACKING
    states = _run(m, ev)
    assert states[0] is State.WAITING and states[1] is State.RECOVERING
    assert states[4] is State.TRACKING and states[6] is State.HOLDING and states[7] is State.TRACKING
    seq = [(a.value, b.value) for _, a, b in m.transitions]
    assert seq == [
        ("WAITING", "RECOVERING"), ("RECOVERING", "TRACKING"), ("TRACKING", "HOLDING"),
        ("HOLDING", "TRACKING"), ("TRACKING", "HOLDING"), ("HOLDING", "STALE"),
        ("STALE", "SAFE_STAND"), ("SAFE_STAND", "RECOVERING"), ("RECOVERING", "TRACKING"),
    ]  # fmt: skip
    stale_at = next(t for t, a, b in m.transitions if b is State.STALE)
    assert stale_at > 140 * MS + 0.1e9  # only after the timeout since the last frame


def test_new_stream_while_tracking_recovers_and_waiting_holds_without_frames():
    m = StateMachine(StateConfig(recover_blend_s=0.0))
    assert _run(m, [(t, False, False) for t in range(0, 2000, 20)])[-1] is State.WAITING
    states = _run(m, [(2000, True, True), (2020, True, False), (2040, True, True), (2060, True, False)])
    assert states == [State.RECOVERING, State.TRACKING, State.RECOVERING, State.TRACKING]


def test_recovering_goes_stale_if_the_stream_stops_again():
    m = StateMachine(StateConfig(stale_timeout_s=0.1, recover_blend_s=1.0))
    states = _run(m, [(0, True, True)] + [(t, False, False) for t in range(20, 200, 20)])
    assert states[0] is State.RECOVERING and states[-1] is State.STALE


def test_late_ticks_hold_then_go_stale():
    m = StateMachine(StateConfig(stale_timeout_s=0.3, late_tick_s=0.1, recover_blend_s=0.0))
    assert _run(m, [(0, True, True), (20, True, False)]) == [State.RECOVERING, State.TRACKING]
    # a fresh frame every tick, but the loop itself ran late: not TRACKING on that tick
    assert m.update(200 * MS, True, 200 * MS, False, tick_gap_s=0.18) is State.HOLDING
    assert m.update(220 * MS, True, 220 * MS, False, tick_gap_s=0.02) is State.TRACKING
    assert m.update(1220 * MS, True, 1220 * MS, False, tick_gap_s=1.0) is State.STALE  # robot unsupervised


def test_transition_history_is_bounded():
    from fast_warp.teleop.states import TRANSITIONS_KEPT

    m = StateMachine(StateConfig(recover_blend_s=0.0))
    events = [(20 * i, i % 2 == 0, i == 0) for i in range(3 * TRANSITIONS_KEPT)]  # TRACKING ↔ HOLDING
    _run(m, events)
    assert len(m.transitions) == TRANSITIONS_KEPT and m.transition_count > 2 * TRANSITIONS_KEPT


def test_status_line_shows_falls():
    # Falls (the robot reset in place) were only in the JSON summary; the live line must show them too.
    import types

    from fast_warp.teleop.tracker import Tracker, TrackerConfig, TrackerStats

    fake = types.SimpleNamespace(
        stats=TrackerStats(sim_resets=3), cfg=TrackerConfig(), _t0=0, state=State.WAITING
    )
    line = Tracker.status_line(fake, now=2_000_000_000)
    assert line.endswith("| falls 3") and line.lstrip().startswith("2.0s")
