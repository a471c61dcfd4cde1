"""What the operator chose in each step: plain data, light enough to exist before anything is imported.

The app holds these from its first frame; the heavy work on them (devices,
OpenCV, SciPy) lives in `labtool.tui.lab` and is imported when a step needs
it, so that `labtool` shows its first screen quickly (bench/tui_startup.py).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from drivers.khepera import DEFAULT_BAUD
from labtool.kinematics.marker import MarkerMount
from labtool.planning.choice import PathPlan

if TYPE_CHECKING:
    from labtool.vision.calibration import BoardView, Chessboard, FloorCalibration, IntrinsicCalibration
    from labtool.vision.camera_model import CameraModel

SIM_IMAGE_SIZE = (640, 480)


# --------------------------------------------------------------------------- the operator's choices


@dataclass
class RobotChoice:
    simulated: bool = True
    port: str = ""
    baud: int = DEFAULT_BAUD
    rtscts: bool = False  # RTS/CTS flow control: the K-Team radio base needs it (at 9600 baud)
    realtime: bool = False  # the simulated robot behind a pseudo-terminal, in real time
    seed: int = 0
    position_targets: bool | None = None  # whether the connected robot's firmware takes C targets
    marker: MarkerMount | None = None  # the marker as mounted, as the tracker uses it (None: the profile's)

    @property
    def url(self) -> str:
        return "mock" if self.simulated else self.port

    @property
    def drive(self) -> str:
        """How the engine drives: `horizon` on a real robot (it stops by itself within the horizon
        if this computer dies) unless Connect found a firmware without C; `speed` for the simulated
        robot, which lives in labtool's own process and so stops with it anyway."""
        if self.simulated or self.position_targets is False:
            return "speed"
        return "horizon"

    def describe(self) -> str:
        if self.simulated:
            return "simulated Khepera II (" + ("real time, pty" if self.realtime else "fast") + ")"
        return f"{self.port} at {self.baud} baud" + (" with RTS/CTS" if self.rtscts else "")


@dataclass
class CameraChoice:
    simulated: bool = True
    source: str = ""  # V4L2 index or path, video file, image folder
    image_size: tuple[int, int] = SIM_IMAGE_SIZE  # of the simulated camera
    record_video: bool = False  # keep the raw frames beside the session (labtool run --record-video)

    @property
    def spec(self) -> str:
        return "sim" if self.simulated else self.source

    def describe(self) -> str:
        if self.simulated:
            return f"simulated camera {self.image_size[0]}x{self.image_size[1]}"
        return self.source or "(no camera chosen)"


# The path form holds the same choice the commands take as path options: one class, one set of
# defaults (labtool/planning/choice.py), so the app and `labtool run` plan the same path.
PathChoice = PathPlan


@dataclass
class CalibrationWork:
    """The camera-calibration step's state: views so far, the fits, the profile in use."""

    board: tuple[int, int, float] = (9, 6, 0.025)  # inner corners (cols, rows), square side (m)
    floor_board: tuple[int, int, float] = (9, 6, 0.06)  # the board laid on the floor
    model: str = "paper"
    marker_height: float | None = None  # of the LEDs above the floor (m); None: not given yet
    views: list[BoardView] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    intrinsics: IntrinsicCalibration | None = None
    floor: FloorCalibration | None = None
    camera: CameraModel | None = None  # with the floor pose: what a run would use
    profile_path: Path | None = None
    use_on_sim: bool = False  # simulated runs track with the saved profile, not the exact model

    def chessboard(self, floor: bool = False) -> Chessboard:
        from labtool.vision.calibration import Chessboard

        return Chessboard(*(self.floor_board if floor else self.board))

    def reset_views(self) -> None:
        self.views.clear()
        self.skipped.clear()
        self.intrinsics = None
        self.floor = None
