"""Closed-loop teleoperation: ZeroMQ SUB → fault filter → state machine → reference → ONNX actor → sim.

Timing: control ticks sit on a drift-free 50 Hz grid of deadlines d_k (monotonic clock). Tick k
fires as soon as a fresh frame has arrived after d_(k−1), or at d_k without one (→ HOLDING): the
simulated robot stays within one period of real time while a frame is acted on right after it
arrives (receive → action latency ≈ compute time, not up to a period of queueing).

Socket: SUB with a small receive queue (RCVHWM, default 64) and a message size cap (MAXMSGSIZE: a
larger message drops its sender's connection). Each wake-up reads at most ``max_drain`` messages and
never past the tick deadline, so a flood cannot starve the control loop; only the newest accepted frame
is annotated (forward kinematics), at the tick: the others count as ``superseded``. Not CONFLATE:
conflation would silently swallow the duplicates, reorders and malformed messages that the tracker must
see to reject and count. Filter per message: malformed → ``malformed[kind]``; physically implausible
(teleop/plausibility.py) → ``rejected[kind]``; another stream id while the current stream is live →
``foreign`` (two publishers on one endpoint: the first keeps control, a warning names the other);
a new stream id otherwise → new stream (sequence restarts). Sequence numbers compare modulo 2^64:
seq == last → duplicate; up to ``REORDER_WINDOW`` behind → out of order; ahead by at most
``MAX_SEQ_JUMP`` → ``gaps`` += missing frames (counted from seq 0, so frames sent before the tracker
joined count too); any other seq is a corrupted number (``seq_jumps``, dropped) unless the next
frame continues it (the publisher restarted its counter: ``seq_resyncs``).
"""

from __future__ import annotations

import collections
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import TextIO

import numpy as np
import zmq

from fast_warp.teleop.observation import RobotState, actor_observation, keypoint_diff
from fast_warp.teleop.plausibility import REJECT_KINDS, PlausibilityConfig, check_frame, joint_range
from fast_warp.teleop.policy import OnnxPolicy
from fast_warp.teleop.publisher import DEFAULT_ENDPOINT
from fast_warp.teleop.reference import ReferenceComposer, StreamBuffer, heading
from fast_warp.teleop.schema import ERROR_KINDS, MAX_KEYPOINTS, Frame, SchemaError, decode, message_size
from fast_warp.teleop.states import TRANSITIONS_KEPT, State, StateConfig, StateMachine
from fast_warp.teleop.world import TeleopWorld

WINDOW = 100_000  # samples kept per latency/error series
SEQ_MOD = 1 << 64  # wire seq is uint64
MAX_SEQ_JUMP = 1 << 20  # frames a stream may lose in one gap (5.8 h at 50 Hz); beyond: a corrupted seq
REORDER_WINDOW = 1024  # a seq at most this far behind is a late frame; further: corrupted or restarted


@dataclass
class TrackerConfig:
    endpoint: str = DEFAULT_ENDPOINT
    rate: float = 50.0  # Hz of the control loop (the sim advances one policy step, 20 ms, per tick)
    duration_s: float | None = None
    queue: int = 64  # SUB receive high-water mark, messages
    states: StateConfig = field(default_factory=StateConfig)
    status_interval_s: float = 1.0  # 0: no status line
    fall_height: float = 0.3  # m: root below this (or a non-finite state) resets the robot in place
    record: bool = False  # keep every tick's observation and action (tests)
    max_drain: int = 256  # messages read per wake-up at most (also never past the tick deadline)
    stream_switch_s: float = 0.25  # another stream id takes over once the current one is silent this long
    plausibility: PlausibilityConfig = field(default_factory=PlausibilityConfig)


def _series() -> collections.deque:
    return collections.deque(maxlen=WINDOW)


@dataclass
class TrackerStats:
    ticks: int = 0
    received: int = 0  # frames accepted
    duplicates: int = 0
    out_of_order: int = 0
    gaps: int = 0  # sequence numbers never received
    streams: int = 0
    malformed: dict[str, int] = field(default_factory=lambda: dict.fromkeys(ERROR_KINDS, 0))
    rejected: dict[str, int] = field(default_factory=lambda: dict.fromkeys(REJECT_KINDS, 0))
    foreign: int = 0  # frames of a second publisher's stream while the current one is live
    seq_jumps: int = 0  # frames with a seq far from the stream's (dropped)
    seq_resyncs: int = 0  # the stream's counter restarted (two consecutive far frames)
    superseded: int = 0  # accepted frames replaced by a newer one before a tick used them
    drain_limited: int = 0  # wake-ups that stopped reading at max_drain or the tick deadline
    overruns: int = 0  # grid slots skipped because a tick ran past the next deadline
    late_ticks: int = 0  # ticks more than late_tick_s after the previous one
    sim_resets: int = 0
    bad_actions: int = 0  # non-finite policy outputs replaced by zeros
    clamped_actions: int = 0  # ticks whose action had to be clamped (PD target beyond a joint's range)
    state_ticks: dict[str, int] = field(default_factory=lambda: {s.value: 0 for s in State})
    # (s since start, from, to): the newest TRANSITIONS_KEPT (bounded memory on a long run)
    transitions: collections.deque = field(default_factory=lambda: collections.deque(maxlen=TRANSITIONS_KEPT))
    transition_count: int = 0
    rx_to_action_ms: collections.deque = field(default_factory=_series)
    pub_to_action_ms: collections.deque = field(default_factory=_series)
    compute_ms: collections.deque = field(default_factory=_series)  # tick start → action
    inference_ms: collections.deque = field(default_factory=_series)
    joint_err: collections.deque = field(default_factory=_series)  # rad, mean over joints
    keypoint_err: collections.deque = field(default_factory=_series)  # m, mean over key points

    def summary(self) -> dict:
        def pct(x) -> dict:
            a = np.asarray(x, dtype=np.float64)
            if a.size == 0:
                return {"n": 0}
            return {"n": int(a.size), "p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)),
                    "mean": float(a.mean()), "max": float(a.max())}  # fmt: skip

        counters = ("ticks", "received", "duplicates", "out_of_order", "gaps", "streams", "foreign",
                    "seq_jumps", "seq_resyncs", "superseded", "drain_limited", "overruns", "late_ticks",
                    "sim_resets", "bad_actions", "clamped_actions", "transition_count")  # fmt: skip
        out = {k: getattr(self, k) for k in counters}
        out.update(malformed=dict(self.malformed), rejected=dict(self.rejected))
        out["state_ticks"] = dict(self.state_ticks)
        out["transitions"] = [list(t) for t in self.transitions]
        for k in (
            "rx_to_action_ms",
            "pub_to_action_ms",
            "compute_ms",
            "inference_ms",
            "joint_err",
            "keypoint_err",
        ):
            out[k] = pct(getattr(self, k))
        return out


class Tracker:
    """Owns a ZeroMQ context + SUB socket, the simulated G1 and the policy; ``run`` blocks."""

    def __init__(self, policy: OnnxPolicy, cfg: TrackerConfig | None = None, out: TextIO | None = None):
        self.cfg = cfg = cfg or TrackerConfig()
        self.policy, self.out = policy, out if out is not None else sys.stderr
        self.world = TeleopWorld(policy.stiffness, policy.damping)
        self.stream = StreamBuffer(nominal_dt=1.0 / cfg.rate)
        d = self.world.data
        self.composer = ReferenceComposer(
            cfg.states, self.stream, d.qpos[0:3].copy(), d.qpos[3:7].copy(), tick_s=1.0 / cfg.rate
        )
        self.machine = StateMachine(cfg.states)
        self.stats = TrackerStats()
        self.last_action = np.zeros(len(policy.default_joint_pos))
        self.records: list[tuple[np.ndarray, np.ndarray]] = []  # (obs, action) per tick with cfg.record
        self._stream_id: int | None = None
        self._last_seq = -1
        self._last_frame: Frame | None = None  # newest accepted frame (plausibility reference)
        self._pending: Frame | None = None  # newest accepted frame not yet annotated (done at the tick)
        self._jump_seq: int | None = None  # a far seq, kept to recognise a restarted counter
        self._warned: set[int] = set()  # foreign stream ids already reported
        self._fresh = self._new_stream = False
        self._fresh_rx_ns = self._fresh_stamp_ns = 0
        self._last_rx_ns: int | None = None
        self._t0 = self._last_tick_ns = time.monotonic_ns()  # (run restarts both)
        lo, hi = joint_range()
        self._target_range = (lo, hi)  # PD targets are clamped onto the joints' range
        scale, q0 = policy.action_scale, policy.default_joint_pos
        self._action_range = ((lo - q0) / scale, (hi - q0) / scale)
        self._ctx = zmq.Context()
        self.socket = self._ctx.socket(zmq.SUB)
        self.socket.setsockopt(zmq.LINGER, 0)
        self.socket.setsockopt(zmq.RCVHWM, cfg.queue)
        self.socket.setsockopt(zmq.MAXMSGSIZE, message_size(MAX_KEYPOINTS))
        self.socket.setsockopt(zmq.SUBSCRIBE, b"")
        self.socket.connect(cfg.endpoint)

    @property
    def state(self) -> State:
        return self.machine.state

    def __enter__(self) -> Tracker:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if not self._ctx.closed:
            self.socket.close(linger=0)
            self._ctx.term()

    # ------------------------------------------------------------------------------ messages
    def _on_message(self, msg: bytes, rx_ns: int) -> None:
        s = self.stats
        try:
            frame = decode(msg)
        except SchemaError as e:
            s.malformed[e.kind] += 1
            return
        new = frame.stream_id != self._stream_id
        if new and self._last_rx_ns is not None and rx_ns - self._last_rx_ns < self.cfg.stream_switch_s * 1e9:
            self._foreign(frame.stream_id)
            return
        gap = min(frame.seq, MAX_SEQ_JUMP) if new else self._seq_gap(frame.seq)
        if gap is None:
            return
        checked, kind = check_frame(frame, None if new else self._last_frame, self.cfg.plausibility,
                                    0.25 / self.cfg.rate)  # fmt: skip
        if not new:
            self._last_seq = frame.seq  # received, even if rejected: not a gap
        if checked is None:
            s.rejected[kind] += 1
            return
        if new:
            self._stream_id, self._new_stream = frame.stream_id, True
            s.streams += 1
        self._last_seq, self._jump_seq = frame.seq, None
        s.gaps += gap
        s.received += 1
        if self._pending is not None:
            s.superseded += 1
        self._pending = self._last_frame = checked
        self._fresh, self._fresh_rx_ns, self._fresh_stamp_ns = True, rx_ns, frame.timestamp_ns
        self._last_rx_ns = rx_ns

    def _seq_gap(self, seq: int) -> int | None:
        """Frames lost before ``seq`` on the current stream, or None (counted) if it is not taken."""
        s, diff = self.stats, (seq - self._last_seq) % SEQ_MOD
        if diff == 0:
            s.duplicates += 1
        elif diff >= SEQ_MOD - REORDER_WINDOW:
            s.out_of_order += 1
        elif diff <= MAX_SEQ_JUMP:
            return diff - 1
        elif self._jump_seq is not None and seq == (self._jump_seq + 1) % SEQ_MOD:
            s.seq_resyncs += 1  # two consecutive far frames: the publisher restarted its counter
            return 0
        else:
            s.seq_jumps += 1
            self._jump_seq = seq
        return None

    def _foreign(self, stream_id: int) -> None:
        self.stats.foreign += 1
        if stream_id not in self._warned and len(self._warned) < 16:
            self._warned.add(stream_id)
            print(f"teleop: ignoring stream {stream_id:08x} while stream {self._stream_id:08x} is live: "
                  "two publishers on one endpoint?", file=self.out, flush=True)  # fmt: skip

    def _drain(self, until_ns: int) -> None:
        """Read what is queued, at most ``max_drain`` messages and not past ``until_ns``."""
        for _ in range(self.cfg.max_drain):
            try:
                msg = self.socket.recv(zmq.NOBLOCK, copy=True)
            except zmq.Again:
                return
            now = time.monotonic_ns()
            self._on_message(msg, now)
            if now >= until_ns:
                break
        self.stats.drain_limited += 1

    # ------------------------------------------------------------------------------- control
    def _tick(self, now: int) -> None:
        s, m, d = self.stats, self.machine, self.world.data
        if self._pending is not None:  # annotate only the newest frame: a flood costs one FK per tick
            self.stream.push(self._pending, new_stream=self._new_stream)
            self._pending = None
        gap_s = (now - self._last_tick_ns) / 1e9
        if gap_s > self.cfg.states.late_tick_s:
            s.late_ticks += 1
        old, entered, n = m.state, m.entered_ns, m.transition_count
        state = m.update(now, self._fresh, self._last_rx_ns, self._new_stream, gap_s)
        if m.transition_count > n:
            held_s = (now - entered) / 1e9
            self.composer.on_transition(old, state, now, d.qpos[0:3].copy(), d.qpos[3:7].copy(), held_s)
            s.transitions.append(((now - self._t0) / 1e9, old.value, state.value))
            s.transition_count += 1
        ref = self.composer.command(state, now)
        robot = RobotState.from_data(d)
        obs = actor_observation(robot, ref, self.last_action, self.policy.default_joint_pos)
        t_inf = time.monotonic_ns()
        action = self.policy.act(obs)
        t_act = time.monotonic_ns()
        if not np.isfinite(action).all():
            s.bad_actions += 1
            action = np.zeros_like(action)
        s.inference_ms.append((t_act - t_inf) / 1e6)
        s.compute_ms.append((t_act - now) / 1e6)
        if self._fresh:
            s.rx_to_action_ms.append((t_act - self._fresh_rx_ns) / 1e6)
            s.pub_to_action_ms.append((t_act - self._fresh_stamp_ns) / 1e6)
        applied = np.clip(action, *self._action_range)  # PD targets within the joints' range
        s.clamped_actions += int(not np.array_equal(applied, action))
        self.world.step(np.clip(self.policy.target(applied), *self._target_range))
        s.joint_err.append(float(np.abs(robot.qpos[7:] - ref.joint_pos).mean()))
        kp = keypoint_diff(robot, ref.keypoints, ref.body_pos_w[0], ref.body_quat_w[0])
        s.keypoint_err.append(float(np.linalg.norm(kp, axis=-1).mean()))
        self.last_action = applied.astype(np.float64)
        if self.world.fallen(self.cfg.fall_height):
            q = d.qpos if np.isfinite(d.qpos).all() else np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
            self.world.reset(float(q[0]), float(q[1]), heading(q[3:7]))
            self.last_action[:] = 0.0
            s.sim_resets += 1
        if self.cfg.record:
            self.records.append((obs, action.copy()))
        s.ticks += 1
        s.state_ticks[state.value] += 1
        self._fresh = self._new_stream = False
        self._last_tick_ns = now

    def status_line(self, now: int) -> str:
        s = self.stats
        n = max(1, int(self.cfg.status_interval_s * self.cfg.rate))
        p = lambda x, q: np.percentile(list(x)[-n:], q) if x else float("nan")  # noqa: E731
        bad = sum(s.malformed.values())
        return (
            f"{(now - self._t0) / 1e9:7.1f}s {self.state.value:<10} rx {s.received} gap {s.gaps} dup "
            f"{s.duplicates} ooo {s.out_of_order} bad {bad} | rx→act p50 {p(s.rx_to_action_ms, 50):.2f} "
            f"p99 {p(s.rx_to_action_ms, 99):.2f} ms | onnx {p(s.inference_ms, 50):.2f} ms | err q "
            f"{p(s.joint_err, 50):.3f} rad kp {p(s.keypoint_err, 50):.3f} m | falls {s.sim_resets}"
        )

    def run(self, stop: threading.Event | None = None) -> TrackerStats:
        """Loop until ``duration_s`` or ``stop``; returns the stats (also ``self.stats``)."""
        cfg, stop = self.cfg, stop or threading.Event()
        period = int(round(1e9 / cfg.rate))
        self._t0 = self._last_tick_ns = time.monotonic_ns()
        deadline = self._t0 + period
        end = None if cfg.duration_s is None else self._t0 + int(cfg.duration_s * 1e9)
        next_status = self._t0 + int(cfg.status_interval_s * 1e9)
        while not stop.is_set():
            now = time.monotonic_ns()
            if end is not None and now >= end:
                break
            if not (now >= deadline or (self._fresh and now > deadline - period)):
                wake = deadline - period if self._fresh else deadline  # fresh but early: next window
                if self.socket.poll(int((wake - now) / 1e6) + 1, zmq.POLLIN):
                    self._drain(wake)
                continue
            self._tick(now)
            deadline += period
            behind = time.monotonic_ns() - deadline
            if behind > 0:  # keep the grid's phase: skip whole slots instead of bursting
                skipped = behind // period + 1
                deadline += skipped * period
                self.stats.overruns += int(skipped)
            if cfg.status_interval_s > 0 and now >= next_status:
                print(self.status_line(now), file=self.out, flush=True)
                next_status += int(cfg.status_interval_s * 1e9)
        return self.stats
