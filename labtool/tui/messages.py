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
    from labtool.session.data import Distance
    from labtool.session.events import Finished, Notice, PhaseEnded, PhaseStarted, Progress
    from labtool.tui.lab import TapedStamp
    from labtool.vision.calibration import FloorCalibration, IntrinsicCalibration
    from labtool.vision.tracker import TrackResult


# The command line's words in the core's sentences, as the app names the same things: its fields
# and keys. Longest first, so that a combined option is replaced before its parts.
APP_WORDS = (
    ("use --camera sim with --robot mock", "choose the simulated camera with the simulated robot (step 1)"),
    ("--camera sim renders the simulated robot: use it with --robot mock",
     "the simulated camera sees only the simulated robot: choose a real camera in step 1"),
    ("give --calibration camera.json (made by 'labtool camera calibrate' and 'labtool camera floor')",
     "calibrate it in step 2 (or load its profile there)"),
    ("give the new calibration with --calibration FILE", "load a camera profile in step 2"),
    ("run 'labtool camera floor' first", "solve the floor pose in step 2 (f) first"),
    ("(--radius/--side/--bound)", "(the radius, side or bound of step 3)"),
    ("--radius/--side/--bound", "the radius, side or bound of step 3"),
    ("lower --speed", "lower the speed (step 3)"),
    ("--model paper", "the paper model (step 2)"),
    ("check that --board counts", "check that the board size counts"),
    ("--board must count", "the board size must count"),
    ("check --board, --charuco", "check the board size"),
    ("--marker-height", "the LEDs' height (step 2)"),
    ("use --drive speed", "the simulated robot"),
    ("or give --image-size", "or calibrate the simulated camera in step 2"),
)


def app_words(text: str) -> str:
    """A sentence written for the command line, in the app's words (fields and steps, not flags)."""
    for cli, app in APP_WORDS:
        text = text.replace(cli, app)
    return text


def failure_text(exc: BaseException) -> str:
    """The operator's sentence of an expected failure; the type and text of an unexpected one."""
    text = str(exc) if isinstance(exc, LabtoolError) else f"unexpected {exc.__class__.__name__}: {exc}"
    return app_words(text)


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
    position_targets: bool | None = None  # whether its firmware takes C (None: the simulated robot)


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
    generation: int = 0  # which reading of the form it answers: a later one makes it stale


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
class TapedRunsRecorded(Message):
    """The straight runs a run just drove for the tape, stamped at rest: their lengths are asked next."""

    folder: Path
    stamps: list[TapedStamp]


@dataclass
class TapedLengthSaved(Message):
    """A taped run's length added to its session (`distance`), or the sentence why it was not."""

    stamp: TapedStamp
    distance: Distance | None
    error: str | None


@dataclass
class EstimatesReady(Message):
    folder: Path
    results: dict[str, Any]  # the `labtool estimate --json` object; empty when estimation failed
    series: dict[str, Any] | None  # validation error over time per method (Fig. 10)
    truth: Params | None = None  # of a simulated session


@dataclass
class SessionsListed(Message):
    rows: list[Any]
