"""A saved session replayed as the capture engine's own event stream, at 1x, faster, or all at once.

The live views (the TUI's Run screen, the live estimate) subscribe to the
engine's events; feeding them the same events rebuilt from a folder makes a
replay look and behave exactly like the run did, whichever tool recorded it
(DESIGN: live capture and replay meet at `SessionData`). Progress is
recomputed from the rows the way the engine computes it, once a second of
session time.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from drivers.clock import Clock, MonotonicClock
from labtool.session.data import SessionData
from labtool.session.events import (
    CommandSent,
    EncoderSample,
    Event,
    Finished,
    Notice,
    PhaseEnded,
    PhaseStarted,
    PoseSample,
    Progress,
)

# Order of simultaneous rows: a phase that ends as the next begins closes first; samples come after.
_PHASE_END, _PHASE_START, _ENCODER, _POSE, _COMMAND, _NOTICE = range(6)


def session_events(data: SessionData, *, progress_every: float = 1.0) -> Iterator[Event]:
    """The session's events in time order, ending with `Finished` (status and reason of the manifest)."""
    rows = _merged_rows(data)
    encoder_times: deque[float] = deque(maxlen=64)
    pose_times: deque[float] = deque(maxlen=64)
    missing = 0
    marker = "missing"
    phase: tuple[str, float, float] | None = None  # name, t0, duration
    next_progress = -math.inf
    enc, poses, cmds = data.encoders, data.poses, data.commands
    t_last = 0.0
    for t, kind, i in rows:
        t_last = t
        if kind == _PHASE_START:
            p = data.phases[i]
            phase = (p.name, p.t0, p.duration)
            yield PhaseStarted(p.t0, p.name, dict(p.path), p.duration)
        elif kind == _PHASE_END:
            p = data.phases[i]
            yield PhaseEnded(p.t1, p.name)
            phase = None
        elif kind == _ENCODER:
            rtt = float(enc.rtt[i]) if enc.rtt is not None else math.nan
            encoder_times.append(t)
            yield EncoderSample(t, int(enc.left[i]), int(enc.right[i]), rtt)
            if t >= next_progress:
                next_progress = t + progress_every
                name, frac = "setup", 0.0
                if phase is not None:
                    name = phase[0]
                    frac = min(1.0, (t - phase[1]) / phase[2]) if phase[2] > 0 else 0.0
                yield Progress(t, name, frac, _rate(encoder_times), _rate(pose_times), missing, 0, 0, marker)
        elif kind == _POSE:
            status = str(poses.status[i])
            marker = status
            if status == "ok":
                pose_times.append(t)
            else:
                missing += 1
            yield PoseSample(t, status, float(poses.x[i]), float(poses.y[i]), float(poses.theta[i]))
        elif kind == _COMMAND:
            assert cmds is not None
            yield CommandSent(t, int(cmds.left[i]), int(cmds.right[i]))
        elif kind == _NOTICE:
            event = data.events[i]
            level = "error" if event.get("kind") == "error" else "warning"
            yield Notice(t, level, str(event.get("message", "")))
    reason = data.manifest.get("reason")
    yield Finished(t_last, data.status, str(reason) if reason else None, data.folder or Path())


def _merged_rows(data: SessionData) -> list[tuple[float, int, int]]:
    """(t, kind, index) of every row, stably sorted by time then kind."""
    parts: list[np.ndarray] = []

    def add(times: np.ndarray, kind: int) -> None:
        n = len(times)
        if n:
            parts.append(np.column_stack([np.asarray(times, float), np.full(n, kind), np.arange(n)]))

    add(np.array([p.t0 for p in data.phases]), _PHASE_START)
    add(np.array([p.t1 for p in data.phases]), _PHASE_END)
    add(data.encoders.t, _ENCODER)
    add(data.poses.t, _POSE)
    if data.commands is not None:
        add(data.commands.t, _COMMAND)
    notices = [
        (float(e["t"]), k)
        for k, e in enumerate(data.events)
        if e.get("kind") in ("warning", "error") and isinstance(e.get("t"), int | float)
    ]
    if notices:
        times, index = zip(*notices, strict=True)
        parts.append(np.column_stack([times, np.full(len(times), _NOTICE), index]))
    if not parts:
        return []
    table = np.vstack(parts)
    order = np.lexsort((table[:, 1], table[:, 0]))
    return [(float(t), int(k), int(i)) for t, k, i in table[order]]


def _rate(times: deque[float]) -> float:
    if len(times) < 2 or times[-1] <= times[0]:
        return 0.0
    return (len(times) - 1) / (times[-1] - times[0])


@dataclass
class Playback:
    """Paces `session_events` against a clock: `speed` times real time, or `None` for all at once.

    `run()` blocks (call it from a worker thread); `stop()` is thread-safe and
    ends the replay at the next event.
    """

    data: SessionData
    speed: float | None = 1.0
    clock: Clock | None = None

    def __post_init__(self) -> None:
        if self.speed is not None and not self.speed > 0:
            raise ValueError("the replay speed must be positive (or None for all at once)")
        self._stopped = threading.Event()

    def stop(self) -> None:
        self._stopped.set()

    @property
    def stopped(self) -> bool:
        return self._stopped.is_set()

    def run(self, emit: Callable[[Event], None]) -> bool:
        """Emit every event; False if stopped before the end."""
        clock = self.clock or MonotonicClock()
        wall0 = clock.now()
        t0: float | None = None
        for event in session_events(self.data):
            if self._stopped.is_set():
                return False
            if self.speed is not None:
                t0 = event.t if t0 is None else t0
                due = wall0 + (event.t - t0) / self.speed
                # Short naps, so that stop() is honoured within 50 ms even in a long pause.
                while (wait := due - clock.now()) > 0 and not self._stopped.is_set():
                    clock.sleep(min(wait, 0.05))
            emit(event)
        return True
