"""Typed messages: how thread workers hand results to the screens (workers never touch widgets)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from textual.message import Message

from labtool.errors import LabtoolError

if TYPE_CHECKING:  # annotations only: the first screen must not wait for OpenCV and SciPy
    from labtool.capture.engine import RunOutcome
    from labtool.kinematics.params import Params
    from labtool.planning.paths import Prediction
    from labtool.session.events import Finished, Notice, PhaseEnded, PhaseStarted, Progress
    from labtool.vision.calibration import FloorCalibration, IntrinsicCalibration
    from labtool.vision.tracker import TrackResult


def failure_text(exc: BaseException) -> str:
    """The operator's sentence of an expected failure; the type and text of an unexpected one."""
    return str(exc) if isinstance(exc, LabtoolError) else f"unexpected {exc.__class__.__name__}: {exc}"


@dataclass
class WorkFailed(Message):
    """A worker's failure, in the operator's words: shown as a notification, never a crash."""

    what: str  # "connect", "camera", "calibration", "run", "estimation", ...
    message: str

    @classmethod
    def of(cls, what: str, exc: BaseException) -> WorkFailed:
        return cls(what, failure_text(exc))


@dataclass
class PortsListed(Message):
    ports: list[tuple[str, str]]


@dataclass
class RobotChecked(Message):
    firmware: str


@dataclass
class CameraChecked(Message):
    description: str


@dataclass
class ViewsChanged(Message):
    """Board views were added; `intrinsics` is the fit over all of them once there are enough."""

    added: list[str]
    intrinsics: IntrinsicCalibration | None
    note: str = ""


@dataclass
class FloorSolved(Message):
    floor: FloorCalibration


@dataclass
class ProfileChanged(Message):
    path: Path
    loaded: bool


@dataclass
class TrackerPreview(Message):
    result: TrackResult | None
    running: bool = True


@dataclass
class PathPreviewed(Message):
    """The planned phases predicted in the arena, or the reason they are refused."""

    predictions: list[tuple[str, Prediction]]
    rejected: str | None
    identifiability: dict[str, Any] | None = None


@dataclass
class RunStarted(Message):
    folder: Path
    replay: bool = False


@dataclass
class RunBatch(Message):
    """What happened in the run since the last batch (a few per second at most)."""

    camera: list[tuple[float, float, float, float]] = field(default_factory=list)  # t, x, y, theta
    odometry: list[tuple[float, float, float]] = field(default_factory=list)  # t, x, y (nominal)
    estimates: list[tuple[float, float, float, float]] = field(default_factory=list)  # t, rR, rL, b
    phases: list[PhaseStarted | PhaseEnded] = field(default_factory=list)
    notices: list[Notice] = field(default_factory=list)
    progress: Progress | None = None
    finished: Finished | None = None

    @property
    def has_news(self) -> bool:
        samples = self.camera or self.odometry or self.estimates
        return bool(samples or self.phases or self.notices or self.progress or self.finished)


@dataclass
class RunEnded(Message):
    outcome: RunOutcome | None  # None for a replay
    folder: Path
    status: str
    reason: str | None


@dataclass
class EstimatesReady(Message):
    folder: Path
    results: dict[str, Any]  # the `labtool estimate --json` object; empty when estimation failed
    series: dict[str, Any] | None  # validation error over time per method (Fig. 10)
    truth: Params | None = None  # of a simulated session


@dataclass
class SessionsListed(Message):
    rows: list[Any]
