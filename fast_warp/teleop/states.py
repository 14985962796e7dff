"""The tracker's fault state machine, pure (time is passed in), one ``update`` per control tick.

    WAITING ──frame──▶ RECOVERING ──blend done──▶ TRACKING ◀──frame── HOLDING
                            ▲    ▲                   │ no fresh frame ──▶ │
                            │    └─new stream────────┘                    │ silent > stale_timeout
                          frame                                           ▼
                       SAFE_STAND ◀──blend done── STALE ◀─────────────────┘ (also from RECOVERING)

WAITING: no frame yet, reference = safe stand. TRACKING: fresh frame this tick. HOLDING: no fresh
frame this tick: hold the last one; on the next frame, back to TRACKING through a short blend.
STALE: publisher silent beyond ``stale_timeout_s``: blend to the safe stand over ``safe_blend_s``,
then SAFE_STAND (stay). Late control ticks count like silence: a tick more than ``late_tick_s`` after
the previous one leaves TRACKING for HOLDING, one more than ``stale_timeout_s`` after it goes to STALE
(the robot ran unsupervised; the stream's frames are no guide to where it is now).
RECOVERING: a (re)started stream: blend from the current reference to the live stream over
``recover_blend_s``, then TRACKING. A new stream id re-enters RECOVERING anywhere.
"""

from __future__ import annotations

import collections
import enum
from dataclasses import dataclass, field

TRANSITIONS_KEPT = 1000  # newest transitions kept (a day of a flapping 25 Hz stream would be ~1 GB)


class State(enum.Enum):
    WAITING = "WAITING"
    TRACKING = "TRACKING"
    HOLDING = "HOLDING"
    STALE = "STALE"
    SAFE_STAND = "SAFE_STAND"
    RECOVERING = "RECOVERING"


@dataclass
class StateConfig:
    stale_timeout_s: float = 0.5  # silence after which the stream counts as gone
    safe_blend_s: float = 1.0  # STALE: reference blend to the safe stand
    recover_blend_s: float = 0.5  # RECOVERING: blend onto a (re)started stream
    hold_blend_max_s: float = 0.1  # HOLDING → TRACKING: blend over min(time held, this)
    late_tick_s: float = 0.1  # a tick this long after the previous one is late: TRACKING → HOLDING


@dataclass
class StateMachine:
    cfg: StateConfig = field(default_factory=StateConfig)
    state: State = State.WAITING
    entered_ns: int = 0  # when the current state began
    # (time ns, from, to), the newest TRANSITIONS_KEPT; ``transition_count`` counts them all
    transitions: collections.deque = field(default_factory=lambda: collections.deque(maxlen=TRANSITIONS_KEPT))
    transition_count: int = 0

    def _go(self, now_ns: int, to: State) -> None:
        self.transitions.append((now_ns, self.state, to))
        self.transition_count += 1
        self.state, self.entered_ns = to, now_ns

    def elapsed_s(self, now_ns: int) -> float:
        return (now_ns - self.entered_ns) / 1e9

    def update(
        self, now_ns: int, fresh: bool, last_frame_ns: int | None, new_stream: bool, tick_gap_s: float = 0.0
    ) -> State:
        """Advance one tick. ``fresh``: a new frame was accepted since the last tick; ``last_frame_ns``:
        receive time of the newest accepted frame; ``new_stream``: it opened a new stream; ``tick_gap_s``:
        time since the previous tick."""
        s, c = self.state, self.cfg
        silent = last_frame_ns is None or (now_ns - last_frame_ns) / 1e9 > c.stale_timeout_s
        active = (State.TRACKING, State.HOLDING, State.RECOVERING)
        if tick_gap_s > c.stale_timeout_s and s in active:
            self._go(now_ns, State.STALE)
        elif tick_gap_s > c.late_tick_s and s is State.TRACKING:
            self._go(now_ns, State.HOLDING)
        elif fresh and (new_stream or s in (State.WAITING, State.STALE, State.SAFE_STAND)):
            self._go(now_ns, State.RECOVERING)
        elif s is State.TRACKING and not fresh:
            self._go(now_ns, State.HOLDING)
        elif s is State.HOLDING and fresh:
            self._go(now_ns, State.TRACKING)
        elif s in (State.HOLDING, State.RECOVERING) and silent:
            self._go(now_ns, State.STALE)
        elif s is State.STALE and self.elapsed_s(now_ns) >= c.safe_blend_s:
            self._go(now_ns, State.SAFE_STAND)
        elif s is State.RECOVERING and self.elapsed_s(now_ns) >= c.recover_blend_s:
            self._go(now_ns, State.TRACKING if fresh else State.HOLDING)
        return self.state
