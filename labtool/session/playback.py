"""A saved session replayed as the capture engine's own event stream, at 1x, faster, or all at once.

The live views (the TUI's Run screen, the live estimate) subscribe to the
engine's events; feeding them the same events rebuilt from a folder makes a
replay look and behave exactly like the run did, whichever tool recorded it
(DESIGN: live capture and replay meet at `SessionData`). Progress is
recomputed from the rows the way the engine computes it, once a second of
session time; the start carries the manifest, and the recorded warnings,
errors, link faults and the final stop come back as the events they were.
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
    LinkEvent,
    Notice,
    PhaseEnded,
    PhaseStarted,
    PoseSample,
    Progress,
    RobotStopped,
    RunStarted,
)

# Order of simultaneous rows: a phase that ends as the next begins closes first; samples come after.
_PHASE_END, _PHASE_START, _ENCODER, _POSE, _COMMAND, _RECORD = range(6)
# events.jsonl kinds that come back as events (the others are the phases, already in the manifest).
_RECORDED = ("warning", "error", "link", "robot_stop")


def session_events(data: SessionData, *, progress_every: float = 1.0) -> Iterator[Event]:
    """The session's events in time order, from `RunStarted` (the manifest) to `Finished` (its status)."""
    rows = _merged_rows(data)
    yield _start(data, rows[0][0] if rows else 0.0)
    encoder_times: deque[float] = deque(maxlen=64)
    pose_times: deque[float] = deque(maxlen=64)
    missing = 0
    link_faults = 0
    marker = "missing"
    phase: tuple[str, float, float] | None = None  # name, t0, duration
    next_progress = -math.inf
    enc, poses, cmds = data.encoders, data.poses, data.commands
    pixels = poses.pixels
    t_last = 0.0
    for t, kind, i in rows:
        t_last = t
        if kind == _PHASE_START:
            p = data.phases[i]
            phase = (p.name, p.t0, p.duration)
            drive, mode = p.info.get("drive"), p.info.get("command_mode")
            yield PhaseStarted(
                p.t0,
                p.name,
                dict(p.path),
                p.duration,
                drive=drive if isinstance(drive, str) else None,
                command_mode=mode if isinstance(mode, str) else None,
            )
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
                yield Progress(
                    t, name, frac, _rate(encoder_times), _rate(pose_times), missing, 0, link_faults, marker
                )
        elif kind == _POSE:
            status = str(poses.status[i])
            marker = status
            if status == "ok":
                pose_times.append(t)
            else:
                missing += 1
            px = None if pixels is None else (*(float(v) for v in pixels[i]),)
            yield PoseSample(
                t, status, float(poses.x[i]), float(poses.y[i]), float(poses.theta[i]), px  # type: ignore[arg-type]
            )
        elif kind == _COMMAND:
            assert cmds is not None
            yield CommandSent(t, int(cmds.left[i]), int(cmds.right[i]))
        elif kind == _RECORD:
            event = _record(t, data.events[i])
            link_faults += isinstance(event, LinkEvent)
            yield event
    reason = data.manifest.get("reason")
    summary = data.manifest.get("summary")
    yield Finished(
        t_last,
        data.status,
        str(reason) if reason else None,
        data.folder or Path(),
        failed=any(e.get("kind") == "error" for e in data.events),
        summary=dict(summary) if isinstance(summary, dict) else {},
    )


def _start(data: SessionData, first_t: float) -> RunStarted:
    """The start as the engine emitted it: the manifest, and the drive of the `run_start` record."""
    record = next((e for e in data.events if e.get("kind") == "run_start"), {})
    drive, period = record.get("drive"), record.get("period")
    return RunStarted(
        min(0.0, first_t),
        dict(data.manifest),
        drive if isinstance(drive, str) else None,
        float(period) if isinstance(period, int | float) and not isinstance(period, bool) else None,
    )


def _record(t: float, event: dict) -> Event:
    kind = event.get("kind")
    if kind == "link":
        return LinkEvent(t, str(event.get("event", "")), str(event.get("detail", "")))
    if kind == "robot_stop":
        return RobotStopped(t)
    return Notice(t, "error" if kind == "error" else "warning", str(event.get("message", "")))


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
    records = [
        (float(e["t"]), k)
        for k, e in enumerate(data.events)
        if e.get("kind") in _RECORDED and isinstance(e.get("t"), int | float) and math.isfinite(e["t"])
    ]
    if records:
        times, index = zip(*records, strict=True)
        parts.append(np.column_stack([times, np.full(len(times), _RECORD), index]))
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
