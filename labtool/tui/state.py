"""The app's memory across steps: the operator's choices, the calibration, the run, the results.

Screens read and write this on the app's thread only; workers get copies of
what they need when they start and send results back in messages.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from labtool.kinematics.params import Params
from labtool.kinematics.profiles import RobotProfile
from labtool.tui.choices import CalibrationWork, CameraChoice, PathChoice, RobotChoice
from labtool.tui.run_model import RunModel

if TYPE_CHECKING:
    from labtool.tui.lab import TapedStamp


@dataclass
class LabState:
    profile: RobotProfile
    sessions_root: Path
    robot: RobotChoice = field(default_factory=RobotChoice)
    camera: CameraChoice = field(default_factory=CameraChoice)
    calibration: CalibrationWork = field(default_factory=CalibrationWork)
    path: PathChoice = field(default_factory=PathChoice)
    firmware: str | None = None
    camera_status: str | None = None
    path_ok: bool = False
    path_problem: str | None = None
    run: RunModel = field(default_factory=RunModel)
    results: dict[str, Any] | None = None
    results_folder: Path | None = None
    series: dict[str, Any] | None = None  # validation error over time per method
    truth: Params | None = None  # of a simulated session
    last_pose: tuple[float, float, float] | None = None  # where the tracker preview last saw the robot
    estimating: bool = False
    done: set[str] = field(default_factory=set)
    taped_folder: Path | None = None  # the session whose taped runs wait for their lengths
    taped: list[TapedStamp] = field(default_factory=list)  # still to be typed, the first asked now
    taped_total: int = 0  # taped runs recorded in that session
    taped_error: str | None = None  # why the length typed last was refused


class RunHandle:
    """Stops whatever is driving the Run view -- an experiment or a replay -- from any thread, at once.

    A stop asked for before the engine exists is remembered and applied the
    moment it is attached, so a Space pressed while the rig is still
    connecting is never lost.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._stopper: Callable[[str], None] | None = None
        self._reason: str | None = None
        self.finished = threading.Event()

    def attach(self, stopper: Callable[[str], None]) -> None:
        with self._lock:
            self._stopper = stopper
            reason = self._reason
        if reason is not None:
            stopper(reason)

    def stop(self, reason: str) -> None:
        with self._lock:
            if self._reason is None:
                self._reason = reason
            stopper = self._stopper
        if stopper is not None:
            stopper(reason)

    @property
    def stop_reason(self) -> str | None:
        with self._lock:
            return self._reason
