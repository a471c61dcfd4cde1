"""The blocking work behind each step of the app: devices, camera calibration, the run, the analysis.

Nothing here imports Textual: the screens call these functions from thread
workers and carry the results back in messages, so every piece can be tested
without a terminal, and the same words ("mock", "/dev/ttyUSB0", "sim", a
folder of images) mean what they mean to `labtool run`.
"""

from __future__ import annotations

import contextlib
import math
import os
import stat
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from drivers.camera import open_source
from drivers.sim.camera import LedMarker
from labtool.capture.engine import RunOptions, RunOutcome
from labtool.capture.rig import (
    Rig,
    RigSpec,
    RobotProbe,
    camera_model_of,
    open_rig,
    probe_robot,
    sim_pinhole,
)
from labtool.capture.run import LabRun, RunRequest, run_session
from labtool.errors import BadInput, CameraFailure, device_errors
from labtool.kinematics.marker import MarkerMount
from labtool.kinematics.params import Params
from labtool.kinematics.profiles import RobotProfile, profile_toml
from labtool.planning.arena import Arena
from labtool.planning.choice import PhasePlan
from labtool.session.data import Distance
from labtool.session.events import Subscriber
from labtool.session.reader import load
from labtool.session.writer import write_results
from labtool.tui.choices import CalibrationWork, CameraChoice, RobotChoice
from labtool.vision.calibration import (
    BoardView,
    FloorCalibration,
    IntrinsicCalibration,
    calibrate_intrinsics,
    detect_board,
    detect_views,
    floor_from_view,
    image_files,
)
from labtool.vision.camera_model import CameraModel
from labtool.vision.floor_scale import board_floor_scale
from labtool.vision.tracker import TrackResult

SIM_MARKER = LedMarker()


# --------------------------------------------------------------------------- setup


def list_serial_ports() -> list[tuple[str, str]]:
    """(device, description) of every serial port present, sorted by device."""
    from serial.tools import list_ports

    return [(p.device, p.description) for p in sorted(list_ports.comports(), key=lambda p: p.device)]


def check_robot(choice: RobotChoice, profile: RobotProfile) -> RobotProbe:
    """Open the robot, read its firmware version (and, on a real one, whether it takes C targets),
    and close it again; raises `RobotFailure`/`BadInput` with the operator's sentence."""
    if choice.simulated:
        rig = open_rig(RigSpec(seed=choice.seed, image_size=(160, 120)), profile)
        try:
            with device_errors():
                return RobotProbe(rig.robot.version(), position_targets=True)
        finally:
            rig.close()
    port = choice.port.strip()
    if not port:
        raise BadInput(
            "type the robot's port (a device such as /dev/ttyUSB0, a /dev/serial/by-id/ name, "
            "socket://HOST:PORT or rfc2217://HOST:PORT), or choose the simulated robot"
        )
    check_port(port)
    return probe_robot(port, baud=choice.baud, profile=profile, rtscts=choice.rtscts)


def check_port(port: str) -> None:
    """A device path that cannot be a serial port is one sentence before the driver tries it.

    pyserial opens a regular file or a FIFO as if it were a port (O_NONBLOCK, then a termios
    error nobody understands); a URL (socket://, rfc2217://, sim://) is pyserial's to judge.
    """
    if "://" in port:
        return
    path = Path(port).expanduser()
    try:
        info = path.stat()
    except FileNotFoundError:
        raise BadInput(
            f"{port}: no such port; plug in the cable or adapter, or press r to list the ports"
        ) from None
    except OSError as exc:
        raise BadInput(f"{port}: cannot be looked at ({exc.strerror or exc})") from None
    if not stat.S_ISCHR(info.st_mode):
        kind = "a folder" if stat.S_ISDIR(info.st_mode) else "a file"
        kind = "a named pipe" if stat.S_ISFIFO(info.st_mode) else kind
        raise BadInput(f"{port}: is {kind}, not a serial port; type a device such as /dev/ttyUSB0")


def check_camera(choice: CameraChoice) -> str:
    """Read one frame from the chosen camera; its size, or `CameraFailure` saying what is wrong."""
    if choice.simulated:
        w, h = choice.image_size
        return f"simulated camera, {w}x{h} at 20 fps"
    frame = grab_frame(choice.source)
    return f"{choice.source}: {frame.shape[1]}x{frame.shape[0]} frames"


def grab_frame(source: str) -> np.ndarray:
    if not source.strip():
        raise BadInput("give the camera: a device number (0), a /dev/video path, a video file or a folder")
    with device_errors(), contextlib.closing(open_source(source)) as cam:
        item = cam.read()
    if item is None:
        raise CameraFailure(f"{source} gave no frame: check the cable, the device number or the file")
    return item[1]


# --------------------------------------------------------------------------- camera calibration


def marker_height(work: CalibrationWork) -> float:
    """The LEDs' height the operator gave, else the simulated marker's (the Khepera's LED turret)."""
    return work.marker_height if work.marker_height is not None else SIM_MARKER.led_height


def add_view(work: CalibrationWork, name: str, image: np.ndarray) -> BoardView:
    """Detect the board in one captured image and keep the view; `BoardNotFound` says what to do."""
    view = detect_board(image, work.chessboard(), name)
    if work.views and view.image_size != work.views[0].image_size:
        raise BadInput(
            f"{name} is {view.image_size[0]}x{view.image_size[1]} but the earlier views are "
            f"{work.views[0].image_size[0]}x{work.views[0].image_size[1]}: keep one camera mode"
        )
    work.views.append(view)
    return view


def load_views(work: CalibrationWork, folder: Path) -> list[BoardView]:
    """Every image in `folder` with the board found; images without it are listed in `work.skipped`.

    The images are read as `labtool camera calibrate` reads them (regular files, without
    blocking); one that is not an image, or of another size, is one sentence.
    """
    if not folder.is_dir():
        raise BadInput(f"{folder} is not a folder of board images")
    views, skipped = detect_views(image_files([folder]), work.chessboard())
    work.views.extend(views)
    work.skipped.extend(skipped)
    return views


def calibrate(work: CalibrationWork) -> IntrinsicCalibration:
    work.intrinsics = calibrate_intrinsics(work.views, work.model, skipped=work.skipped)
    work.floor = None
    return work.intrinsics


def solve_floor(work: CalibrationWork, image: np.ndarray, name: str = "floor view") -> FloorCalibration:
    if work.intrinsics is None:
        raise BadInput("calibrate the intrinsics first: capture or load at least 3 board views")
    board = work.chessboard(floor=True)
    view = detect_board(image, board, name)
    work.floor = floor_from_view(work.intrinsics.camera, view, marker_height=marker_height(work))
    # The app's board squares are as configured; unmeasured, a print's usual error (floor_scale.py).
    height_std = float(work.floor.centre_std[2])
    work.floor.camera.scale_std = board_floor_scale(work.floor.camera, height_std, board.square, None)
    work.camera = work.floor.camera
    return work.floor


def save_profile(work: CalibrationWork, path: Path) -> Path:
    if work.camera is None:
        raise BadInput("nothing to save yet: calibrate the camera and its floor pose, or load a profile")
    work.camera.save(path)
    work.profile_path = path
    return path


def load_profile_file(work: CalibrationWork, path: Path) -> CameraModel:
    camera = CameraModel.load(path)
    if not camera.has_floor:
        raise BadInput(f"{path} has no floor pose yet: calibrate the floor before using it for a run")
    work.camera = camera
    work.profile_path = path
    if camera.marker_height is not None:
        work.marker_height = camera.marker_height
    return camera


# --------------------------------------------------------------------------- the arena and the rig


def sim_uses_profile(camera: CameraChoice, work: CalibrationWork) -> bool:
    """Whether a simulated run tracks with the operator's saved profile (to see what it does)."""
    return camera.simulated and work.use_on_sim and work.profile_path is not None and work.camera is not None


def sim_calibration_note(work: CalibrationWork) -> str:
    """What the simulated camera's calibration step is for, said where it is done."""
    if work.use_on_sim and work.profile_path is not None:
        return (
            f"simulated runs track with {work.profile_path}: its errors reach the estimates, as in a lab "
            "(untick to track with the simulated camera's exact model again)"
        )
    if work.use_on_sim:
        return "save the profile first: simulated runs track with the saved profile once there is one"
    return (
        "simulated runs track with the simulated camera's exact model: this is a rehearsal; to see "
        "a calibration's effect, save the profile and tick the box below"
    )


def camera_in_use(camera: CameraChoice, work: CalibrationWork) -> CameraModel | None:
    """The calibration a run would use: the simulated camera's own, or the loaded/calibrated profile."""
    if camera.simulated and not sim_uses_profile(camera, work):
        return camera_model_of(sim_pinhole(camera.image_size), SIM_MARKER.led_height)
    return work.camera


def arena_for(camera: CameraChoice, work: CalibrationWork) -> Arena | None:
    model = camera_in_use(camera, work)
    if model is None or not model.has_floor:
        return None
    height = model.marker_height if model.marker_height is not None else marker_height(work)
    return Arena.from_camera(model, height)


def save_robot_profile(profile: RobotProfile, marker: MarkerMount, path: Path) -> Path:
    """The robot profile with the marker as the operator measured it, as a TOML file that
    `labtool run --profile` and `labtool tui --profile` read (docs/profiles.md)."""
    from labtool.files.writing import write_atomic

    return write_atomic(path, profile_toml(replace(profile, marker=marker)))


def lab_rig_spec(robot: RobotChoice, camera: CameraChoice, work: CalibrationWork) -> RigSpec:
    """The rig the operator chose in steps 1 and 2, as `labtool run` would name it.

    The choices that cannot go together are refused here in the app's words (its steps and
    fields); the rig would say the same with the command line's options.
    """
    if camera.simulated and not robot.simulated:
        raise BadInput("the simulated camera sees only the simulated robot: choose a real camera in step 1")
    if robot.simulated and not camera.simulated:
        raise BadInput("a real camera cannot see the simulated robot: choose the simulated camera in step 1")
    if not robot.simulated and not camera.simulated and work.profile_path is None:
        raise BadInput("a real camera needs its calibration: save or load a camera profile in step 2")
    return RigSpec(
        robot=robot.url,
        camera=camera.spec,
        realtime=robot.realtime,
        seed=robot.seed,
        baud=robot.baud,
        rtscts=robot.rtscts and not robot.simulated,
        # The simulated camera's calibration step is a rehearsal (docs/tui.md): the simulated rig
        # tracks with the camera's true model, so a run shows the estimator, not the rehearsal --
        # unless the operator asks to see what the calibration does (`use_on_sim`).
        calibration=work.profile_path if not camera.simulated or sim_uses_profile(camera, work) else None,
        marker=robot.marker,
        image_size=camera.image_size,
    )


def open_lab_rig(
    robot: RobotChoice, camera: CameraChoice, work: CalibrationWork, profile: RobotProfile
) -> Rig:
    """The rig for a tracker preview (the robot is connected, the camera streaming)."""
    return open_rig(lab_rig_spec(robot, camera, work), profile)


def preview_poses(rig: Rig, seconds: float) -> Sequence[TrackResult]:
    """Track the camera for `seconds` of the rig's clock with the robot standing still."""
    return rig.feed.pump(rig.clock.now() + seconds)


def describe_pose(result: TrackResult | None) -> str:
    if result is None:
        return "no frame yet"
    if result.ok:
        return (
            f"marker ok at x {result.x * 1000:.0f} mm, y {result.y * 1000:.0f} mm, "
            f"heading {np.degrees(result.theta):.0f}°"
        )
    return f"marker {result.status}" + (f": {result.reason}" if result.reason else "")


# --------------------------------------------------------------------------- the run


def run_experiment(
    robot: RobotChoice,
    camera: CameraChoice,
    work: CalibrationWork,
    profile: RobotProfile,
    plans: Sequence[PhasePlan],
    *,
    sessions_root: Path,
    path_kind: str,
    subscribers: Sequence[Subscriber],
    on_start: Callable[[LabRun], None],
    options: RunOptions | None = None,
) -> RunOutcome:
    """Record one session under `sessions_root` through the run facade; blocks for the whole run.

    `options` are the engine's (`labtool run --drive/--horizon/--marker-timeout`; the app keeps
    their defaults). `on_start(lab)` is called once the session exists and before the robot
    moves, so that the caller can hand `lab.request_stop` to the operator's stop key.
    """
    request = RunRequest(
        plans=plans,
        profile=profile,
        rig=lab_rig_spec(robot, camera, work),
        options=options or RunOptions(),
        path_kind=path_kind,
        component="tui",
        root=sessions_root,
        record_video="auto" if camera.record_video else None,
    )
    outcome = run_session(request, subscribers=subscribers, on_start=on_start)
    with _RECORDED_LOCK:
        _RECORDED.add(_key(outcome.folder))
    return outcome


# The sessions this process recorded (run_experiment): the only ones whose analysis writes
# results.json without being asked (analyse_session).
_RECORDED: set[str] = set()
_RECORDED_LOCK = threading.Lock()


def _key(folder: Path) -> str:
    return os.path.realpath(folder)


def _just_recorded(folder: Path) -> bool:
    with _RECORDED_LOCK:
        return _key(folder) in _RECORDED


# --------------------------------------------------------------------------- after the run


def analyse_session(
    folder: Path, *, save: bool | None = None
) -> tuple[dict[str, Any], dict[str, Any] | None, Params | None]:
    """Estimate and validate a saved session as `labtool estimate` does.

    Returns the `estimate --json` object, the validation error over time of
    each method (seconds since the validation start, metres: the paper's
    Fig. 10) and the simulator's truth when the session has one.

    results.json is written (`save`) only for a session this app has just recorded, as
    `labtool run` writes it after a run; a session opened or replayed from disk is never
    modified (docs/session-format.md) -- the operator's "Save results" writes it on request.
    `save=None` decides by that rule; True or False overrides it.
    """
    from labtool.estimation import estimate_session  # scipy: not at start-up (bench/tui_startup.py)

    data = load(folder)
    results = estimate_session(data)
    payload = results.to_json()
    if save is None:
        save = _just_recorded(folder)
    if save:
        write_results(folder, payload)
    series = None
    if results.validation:
        series = {}
        for name, v in results.validation.items():
            t = np.asarray(v.t, dtype=float)
            series[name] = {
                "t": (t - t[0]).tolist() if t.size else [],
                "pos_error": np.asarray(v.pos_err).tolist(),
            }
    return payload, series, data.truth


def export_session(folder: Path, fmt: str) -> Path:
    """Write one of `labtool export`'s formats into the session folder; the path written."""
    from labtool.export.formats import export  # matplotlib and scipy.io: only when asked

    return export(folder, fmt)


# --------------------------------------------------------------------------- the taped runs


@dataclass(frozen=True)
class TapedStamp:
    """One straight run the app drove for the tape: its rests and how far the wheels say it went."""

    index: int  # 1, 2, ... among the run's taped runs, as the operator counted them
    t0: float  # session s, at rest before the run
    t1: float  # at rest after it
    rolled: float  # m by the nominal radii: about what the tape should read

    @property
    def name(self) -> str:
        return f"taped run {self.index}"


def taped_stamps(folder: Path) -> list[TapedStamp]:
    """The taped runs of a session just recorded, stamped at rest from its counts; a run skipped, or
    cut short by a stop before it came to rest, is left out (nothing there to measure)."""
    from labtool.kinematics.odometry import wheel_angles
    from labtool.session.amend import recorded_runs
    from labtool.session.distances import rolled_between

    data = load(folder)
    enc = data.encoders
    right, left = wheel_angles(enc.right, data.ticks_per_rev), wheel_angles(enc.left, data.ticks_per_rev)
    out = []
    for k, (_, stamps) in enumerate(recorded_runs(data), 1):
        if stamps is not None:
            out.append(TapedStamp(k, *stamps, rolled_between(enc.t, right, left, *stamps, data.nominal)))
    return out


def save_taped_length(folder: Path, stamp: TapedStamp, metres: str, std: str) -> Distance:
    """The length the operator read on the tape (and its std, default 1 mm), checked and added to the
    session as `labtool session add-distance` adds it; one sentence for what is not a length."""
    from labtool.session.amend import add_distances
    from labtool.session.distances import DEFAULT_STD, checked

    def number(text: str, what: str, default: float | None = None) -> float:
        text = text.strip()
        if not text and default is not None:
            return default
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not math.isfinite(value):
            raise BadInput(
                f"{stamp.name}: the {what} {text!r} is not a number of metres; type what the tape reads "
                f"between the marks, e.g. {stamp.rolled:.3f}"
            )
        return value

    distance = checked(
        Distance(stamp.t0, stamp.t1, number(metres, "length"), number(std, "std", DEFAULT_STD)), stamp.name
    )
    add_distances(folder, [distance], names=[stamp.name])
    return distance
