"""Publish frames over ZeroMQ at a fixed rate, drift-free, with optional fault injection for testing.

Frame i is produced at t0 + i/rate on the monotonic clock (a late slot never shifts later ones;
after a stall longer than a period the missed slots are skipped, not burst) and stamped with the
production time. The socket is an XPUB bound to the endpoint: it sends like a PUB
and also sees subscriptions, so ``wait_subscriber_s`` can hold the first frame until a subscriber
is there (no slow-joiner loss; tests count every injected fault exactly).

Faults (``FaultConfig``), drawn per frame from one seeded generator: at most one of drop (the
sequence number is skipped), duplicate (sent twice) or reorder (sent after the next frame); an
independent extra garbage message of a random malformation kind; and a send delay U[0, jitter]
that keeps the order. Every injection is recorded in ``PublisherStats``.
"""

from __future__ import annotations

import collections
import secrets
import threading
import time
from dataclasses import dataclass, field, replace

import numpy as np
import zmq

from fast_warp.teleop.schema import CRC, HEADER, Frame, decode, encode
from fast_warp.teleop.source import FrameSource

DEFAULT_ENDPOINT = "tcp://127.0.0.1:5556"
GARBAGE_KINDS = ("short", "magic", "version", "length", "checksum", "nonfinite", "quaternion")


@dataclass
class FaultConfig:
    drop: float = 0.0  # probability a frame is not sent
    duplicate: float = 0.0  # probability a frame is sent twice
    reorder: float = 0.0  # probability a frame is held back and sent after the next one
    garbage: float = 0.0  # probability a malformed message follows a frame
    jitter_s: float = 0.0  # extra send delay U[0, jitter_s] (order kept)
    seed: int = 0

    def __post_init__(self):
        if min(self.drop, self.duplicate, self.reorder, self.garbage, self.jitter_s) < 0:
            raise ValueError("fault probabilities and jitter must be >= 0")
        if self.drop + self.duplicate + self.reorder > 1.0:
            raise ValueError("drop + duplicate + reorder must be <= 1 (they exclude each other)")


@dataclass
class PublisherConfig:
    endpoint: str = DEFAULT_ENDPOINT
    rate: float = 50.0  # Hz
    max_frames: int | None = None  # stop after this many produced frames
    duration_s: float | None = None
    wait_subscriber_s: float = 0.0  # hold the first frame until a subscriber (at most this long)
    faults: FaultConfig = field(default_factory=FaultConfig)


@dataclass
class PublisherStats:
    stream_id: int = 0
    produced: int = 0  # frames taken from the source (= sequence numbers used)
    sent: int = 0  # messages sent (frames, duplicates and garbage)
    late_slots: int = 0  # slots skipped because the host stalled for more than a period
    dropped: list[int] = field(default_factory=list)  # sequence numbers
    duplicated: list[int] = field(default_factory=list)
    reordered: list[int] = field(default_factory=list)
    garbage: dict[str, int] = field(default_factory=lambda: dict.fromkeys(GARBAGE_KINDS, 0))

    def summary(self) -> dict:
        d = {k: getattr(self, k) for k in ("stream_id", "produced", "sent", "late_slots")}
        d.update({k: len(getattr(self, k)) for k in ("dropped", "duplicated", "reordered")})
        d["garbage"] = dict(self.garbage)
        return d


def make_garbage(kind: str, valid: bytes, rng: np.random.Generator) -> bytes:
    """A message that ``decode`` rejects with exactly ``kind`` (derived from a valid one)."""
    raw = bytearray(valid)
    if kind == "short":
        return rng.bytes(int(rng.integers(0, HEADER.size)))
    if kind == "magic":
        return b"\x00" + rng.bytes(int(rng.integers(HEADER.size + CRC.size, 2 * len(valid))))
    if kind == "version":
        raw[4:6] = (999).to_bytes(2, "little")
        return bytes(raw)
    if kind == "length":
        return bytes(raw[:-4]) if rng.random() < 0.5 else bytes(raw) + b"\x00" * 4
    if kind == "checksum":
        raw[HEADER.size + int(rng.integers(0, len(raw) - HEADER.size - 4))] ^= 0x40
        return bytes(raw)
    f = decode(valid)
    if kind == "nonfinite":
        joints = f.joint_pos.copy()
        joints[int(rng.integers(0, joints.size))] = np.nan
        return encode(replace(f, joint_pos=joints))
    if kind == "quaternion":
        return encode(replace(f, root_quat=np.zeros(4, np.float32)))
    raise ValueError(f"unknown garbage kind {kind!r}")


class Publisher:
    """Owns one ZeroMQ context and XPUB socket; ``run`` streams until the source ends or ``stop``."""

    def __init__(self, source: FrameSource, cfg: PublisherConfig | None = None):
        self.source, self.cfg = source, cfg or PublisherConfig()
        if self.cfg.rate <= 0:
            raise ValueError(f"rate must be > 0, got {self.cfg.rate}")
        self.stats = PublisherStats(stream_id=secrets.randbits(32))
        self._rng = np.random.default_rng(self.cfg.faults.seed)
        self._ctx = zmq.Context()
        self.socket = self._ctx.socket(zmq.XPUB)
        self.socket.setsockopt(zmq.LINGER, 0)
        self.socket.setsockopt(zmq.SNDHWM, 1000)
        self.socket.bind(self.cfg.endpoint)

    def __enter__(self) -> Publisher:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if not self._ctx.closed:
            self.socket.close(linger=0)
            self._ctx.term()

    def wait_for_subscriber(self, timeout_s: float, stop: threading.Event | None = None) -> bool:
        """True once a subscription message arrived (XPUB forwards them), False after the timeout."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and not (stop and stop.is_set()):
            if self.socket.poll(50, zmq.POLLIN):
                self.socket.recv()
                return True
        return False

    def _plan(self, frame: Frame) -> tuple[list[bytes], list[bytes], bool]:
        """(frame messages, garbage messages, hold for reorder) of one produced frame."""
        f, s, rng = self.cfg.faults, self.stats, self._rng
        msg = encode(frame)
        u = rng.random()
        msgs = [] if u < f.drop else [msg, msg] if u < f.drop + f.duplicate else [msg]
        (s.dropped if u < f.drop else s.duplicated if len(msgs) == 2 else []).append(frame.seq)
        garbage = []
        if rng.random() < f.garbage:
            kind = GARBAGE_KINDS[int(rng.integers(0, len(GARBAGE_KINDS)))]
            s.garbage[kind] += 1
            garbage.append(make_garbage(kind, msg, rng))
        return msgs, garbage, f.drop + f.duplicate <= u < f.drop + f.duplicate + f.reorder

    def run(self, stop: threading.Event | None = None) -> PublisherStats:
        cfg = self.cfg
        stop = stop or threading.Event()
        if cfg.wait_subscriber_s > 0:
            self.wait_for_subscriber(cfg.wait_subscriber_s, stop)
        self._period = int(round(1e9 / cfg.rate))
        self._t0 = time.monotonic_ns()
        self._end = None if cfg.duration_s is None else self._t0 + int(cfg.duration_s * 1e9)
        self._pending: collections.deque[tuple[int, bytes]] = collections.deque()  # (send time, message)
        self._held: tuple[int, list[bytes]] | None = None  # reordered frame waiting for the next one
        self._last_send, finished = 0, False
        while not stop.is_set():
            now = time.monotonic_ns()
            while self._pending and self._pending[0][0] <= now:
                self.socket.send(self._pending.popleft()[1], copy=False)
                self.stats.sent += 1
            slot = self._t0 + self.stats.produced * self._period
            if not finished and now - slot > self._period:  # stalled: skip whole slots, never burst
                skipped = (now - slot) // self._period
                self._t0 += skipped * self._period
                self.stats.late_slots += int(skipped)
                slot += skipped * self._period
            if not finished and now >= slot:
                finished = not self._produce(now, slot)
                continue
            if finished and not self._pending:
                break
            wake = [self._pending[0][0]] if self._pending else []
            if not finished:
                wake.append(slot)
            delay = (min(wake) - time.monotonic_ns()) / 1e9
            if delay > 0:
                stop.wait(delay)
        return self.stats

    def _produce(self, now: int, slot: int) -> bool:
        """Take the slot's frame from the source and queue its messages; False when finished."""
        cfg, s = self.cfg, self.stats
        more = cfg.max_frames is None or s.produced < cfg.max_frames
        more = more and (self._end is None or now < self._end)
        frame = self.source.next_frame() if more else None
        if frame is None:
            if self._held is not None:  # nothing came after it: it goes out in order, not reordered
                self._pending.extend((max(now, self._last_send), m) for m in self._held[1])
                self._held = None
            return False
        frame = replace(frame, seq=s.produced, timestamp_ns=now, stream_id=s.stream_id)
        s.produced += 1
        msgs, garbage, hold = self._plan(frame)
        if hold and self._held is None:
            self._held, msgs = (frame.seq, msgs), []
        elif self._held is not None and msgs:  # the held frame goes out right after this one
            s.reordered.append(self._held[0])
            msgs, self._held = msgs + self._held[1], None
        msgs += garbage
        send_at = max(now + int(self._rng.uniform(0.0, cfg.faults.jitter_s) * 1e9), self._last_send)
        self._last_send = send_at
        self._pending.extend((send_at, m) for m in msgs)
        return True
