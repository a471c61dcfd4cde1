"""What a run emits, live or replayed: the events the capture engine sends to its subscribers.

The same types come from `labtool.capture.engine` during a run and from
`labtool.session.playback` when a saved session is played back, so that the
app's views and the live estimate cannot tell the two apart.

A run is a start, a stream of timestamped events and a stop, as in Bluesky's
event model: `RunStarted` carries the session's manifest, `Finished` its status
and reason, and everything in between is what the session recorder
(`labtool.capture.recording.SessionRecorder`) writes, row by row. The engine
itself writes nothing: a subscriber that is given every event can write the
whole folder.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class RunStarted:
    """The start, at session time 0: the manifest as the engine knows it (robot with its firmware,
    camera, simulation, software), and how it will drive."""

    t: float
    manifest: dict[str, Any]
    drive: str | None  # "speed" or "horizon" (None when a replayed session does not say)
    period: float | None  # s between robot ticks


@dataclass(frozen=True)
class PhaseStarted:
    t: float
    name: str
    path: dict[str, Any]
    duration: float
    drive: str | None = None  # "open-loop" or "closed-loop" (camera feedback), when known
    command_mode: str | None = None  # "speed" or "horizon", when known


@dataclass(frozen=True)
class PhaseEnded:
    t: float
    name: str


@dataclass(frozen=True)
class EncoderSample:
    t: float
    left: int
    right: int
    rtt: float


@dataclass(frozen=True)
class PoseSample:
    t: float
    status: str
    x: float
    y: float
    theta: float
    pixels: tuple[float, float, float, float] | None = None  # u, v of the front and back LEDs


@dataclass(frozen=True)
class CommandSent:
    t: float
    left: int
    right: int


@dataclass(frozen=True)
class LinkEvent:
    """A fault the robot link recovered from (timeout, garbled line, reconnect, ...), as the driver
    reported it; the session's events.jsonl keeps each one (kind `link`)."""

    t: float
    kind: str
    detail: str


@dataclass(frozen=True)
class RobotStopped:
    """The robot acknowledged the final stop (its last command was 0, 0)."""

    t: float


@dataclass(frozen=True)
class Progress:
    """Once a second or so: how the run goes."""

    t: float
    phase: str
    phase_fraction: float
    encoder_rate: float
    camera_rate: float
    missing_poses: int
    late_ticks: int
    link_faults: int
    marker: str


@dataclass(frozen=True)
class Notice:
    t: float
    level: str  # "warning" or "error"
    message: str


@dataclass(frozen=True)
class Finished:
    """The stop: how the run ended. `failed` says an error ended it (rather than the schedule or a
    stop without one); `summary` holds the run's totals for the manifest (e.g. `link`)."""

    t: float
    status: str
    reason: str | None
    folder: Path
    failed: bool = False
    summary: dict[str, Any] = field(default_factory=dict)


Event = (
    RunStarted
    | PhaseStarted
    | PhaseEnded
    | EncoderSample
    | PoseSample
    | CommandSent
    | LinkEvent
    | RobotStopped
    | Progress
    | Notice
    | Finished
)
Subscriber = Callable[[Event], None]
