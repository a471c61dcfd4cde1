"""What a run emits, live or replayed: the events the capture engine sends to its subscribers.

The same types come from `labtool.capture.engine` during a run and from
`labtool.session.playback` when a saved session is played back, so that the
app's views and the live estimate cannot tell the two apart.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class PhaseStarted:
    t: float
    name: str
    path: dict[str, Any]
    duration: float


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


@dataclass(frozen=True)
class CommandSent:
    t: float
    left: int
    right: int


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
    t: float
    status: str
    reason: str | None
    folder: Path


Event = PhaseStarted | PhaseEnded | EncoderSample | PoseSample | CommandSent | Progress | Notice | Finished
Subscriber = Callable[[Event], None]
