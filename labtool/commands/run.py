"""`labtool run`: drive a real or simulated experiment end to end and save the session (docs/cli.md)."""

from __future__ import annotations

import argparse
import contextlib
import math
import signal
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from types import FrameType
from typing import Any

from labtool.capture.engine import DRIVE_MODES, RunOptions
from labtool.capture.rig import RigSpec, no_driver, probe_robot
from labtool.capture.run import LabRun, RunRequest
from labtool.commands.numbers import baud, image_size, number, true_params
from labtool.commands.path_options import (
    add_marker_option,
    add_path_options,
    add_profile_option,
    path_plan_from,
    profile_from,
)
from labtool.errors import BadInput, Interrupted, LabtoolError, Terminated
from labtool.kinematics.profiles import RobotProfile
from labtool.session.events import Finished, Notice, PhaseStarted, Progress


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "run",
        help="drive a real or simulated experiment end to end and save the session",
        description="Drive the robot along an identification path and a validation path while the "
        "encoders and the camera are recorded, save the session, and print the estimates.",
    )
    p.add_argument("--robot", default="mock", help="serial device, pyserial URL, or 'mock' (the default)")
    p.add_argument(
        "--camera",
        help="V4L2 index or path, video file, image folder, or 'sim' (the default with --robot mock)",
    )
    p.add_argument("--calibration", type=Path, help="camera.json of a real camera")
    add_profile_option(p)
    add_marker_option(
        p,
        "the marker as mounted on the robot: LED separation, the LED midpoint's offset from the wheel-axle "
        "midpoint forward and left (metres), its yaw (degrees); the tracker uses it (default: the profile's)",
        tag=True,
    )
    add_path_options(p)
    p.add_argument("--out", type=Path, help="session folder to create (default sessions/<id>)")
    p.add_argument(
        "--record-video",
        nargs="?",
        const="auto",
        choices=("auto", "huffyuv", "ffv1", "mjpg"),
        metavar="CODEC",
        help="keep the camera's raw frames beside the session (video.mkv and frames.csv) for "
        "'replay --retrack --source video'; CODEC huffyuv (lossless, the auto choice), ffv1 "
        "(lossless, slower), mjpg (lossy)",
    )
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--fast", action="store_true", help="simulated robot in-process, faster than real time")
    mode.add_argument(
        "--realtime", action="store_true", help="simulated robot on a pseudo-terminal, real time"
    )
    follow = p.add_mutually_exclusive_group()
    follow.add_argument(
        "--follow",
        dest="follow",
        action="store_true",
        default=True,
        help="follow the planned path with camera feedback (default)",
    )
    follow.add_argument(
        "--open-loop", dest="follow", action="store_false", help="send the schedule as planned"
    )
    p.add_argument(
        "--drive",
        choices=DRIVE_MODES,
        help="horizon: C targets a short horizon ahead, the robot stops by itself if the host dies "
        "(the default on a real robot whose firmware takes C); speed: D commands (the simulated "
        "robot's default: it lives and dies with labtool's process)",
    )
    p.add_argument(
        "--horizon",
        type=number("--horizon", unit="s", above=0.0, maximum=10.0, example="0.5"),
        default=0.5,
        help="horizon of --drive horizon, s (default 0.5)",
    )
    p.add_argument("--baud", type=baud, default=38400, help="the robot's line speed (default 38400)")
    p.add_argument(
        "--rtscts",
        action="store_true",
        help="RTS/CTS hardware flow control on the robot's line: the K-Team radio base needs it "
        "(with --baud 9600); the serial cable does not",
    )
    p.add_argument(
        "--log-wire",
        type=Path,
        metavar="FILE",
        help="write every byte of the robot link, both ways, with its time, to FILE (a new file): a "
        "transcript the test suite can replay (docs/khepera.md)",
    )
    p.add_argument(
        "--true",
        type=true_params,
        metavar="R_RIGHT,R_LEFT,WHEELBASE",
        help="mock robot: true parameters, metres or with a unit (7.95mm,8.03mm,54.2mm)",
    )
    p.add_argument(
        "--slip",
        type=number("--slip", unit="m per sqrt(m)", minimum=0.0, maximum=0.1, example="0.0005"),
        default=0.0,
        help="mock robot: wheel slip, m per sqrt(m)",
    )
    p.add_argument(
        "--fault-rate",
        type=number("--fault-rate", unit="(a probability)", minimum=0.0, maximum=1.0, example="0.01"),
        default=0.0,
        help="mock robot: link faults per command",
    )
    p.add_argument(
        "--image-size",
        type=image_size,
        default="1024x768",
        help="simulated camera resolution (default 1024x768)",
    )
    p.add_argument(
        "--marker-timeout",
        type=number("--marker-timeout", unit="s", above=0.0, maximum=3600.0, example="2"),
        default=2.0,
        help="stop when the marker is lost this long, s",
    )
    p.add_argument("--json", action="store_true", help="print the estimate --json object on stdout")
    p.set_defaults(func=run)


class SignalGuard:
    """`labtool run`'s signals, from the first argument checked to the last line of the report.

    Ctrl-C, SIGTERM and SIGHUP (an SSH drop) all end the command with the robot stopped and
    the session finalised, and exit 130 (143 for SIGTERM), wherever they land:

    - while the run is open, the signal asks it to stop (`request_stop`): the engine stops the
      robot and finalises the session with "stopped by SIGTERM";
    - during the set-up (paths, rig, folder), it is kept until the run exists, which then stops
      at its first tick -- raising in the middle of opening a port could leave it half open;
    - after the run (the estimate that follows a saved session), it raises `Interrupted` or
      `Terminated`, which the CLI prints as one line with its exit code.

    Only the first signal counts: a second or third Ctrl-C while the first is being honoured
    changes nothing, up to the end of the process (one used to land after the command had
    returned and end the process by the raw SIGINT, exit -2).
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)

    def __init__(self) -> None:
        self.received: tuple[str, LabtoolError] | None = None
        self._lab: LabRun | None = None
        self._after = False
        self._previous: dict[signal.Signals, Any] = {}

    def __enter__(self) -> SignalGuard:
        self._previous = {s: signal.signal(s, self._handler) for s in self.SIGNALS}
        return self

    def __exit__(self, *exc: object) -> None:
        """Restore the handlers -- unless a signal came: the exit code is decided then, and a
        repeated Ctrl-C landing on the way out of the interpreter must not turn it into -2."""
        for s, handler in self._previous.items():
            signal.signal(s, handler if self.received is None else signal.SIG_IGN)

    @contextlib.contextmanager
    def running(self, lab: LabRun) -> Iterator[None]:
        """The window in which a signal stops `lab` rather than raising."""
        self._lab = lab
        if self.received is not None:  # it came during the set-up
            lab.request_stop(*self.received)
        try:
            yield
        finally:
            self._lab = None
            self._after = True

    def _handler(self, signum: int, frame: FrameType | None) -> None:
        if self.received is not None:
            return
        name = signal.Signals(signum).name
        reason = f"stopped by {name}"
        error = Terminated(reason) if signum == signal.SIGTERM else Interrupted(reason)
        self.received = (reason, error)
        if self._lab is not None:
            self._lab.request_stop(reason, error)
        elif self._after:
            raise error


class ProgressPrinter:
    """A progress bar on a terminal (rich.progress), plain lines every few seconds otherwise (logs, CI).

    Called on the engine's thread; the bar is redrawn at each `Progress` event (about once a
    second), never from a thread of its own, so nothing is left running when the run ends.
    """

    def __init__(self, stream: Any = None, every: float = 5.0) -> None:
        self.stream = sys.stderr if stream is None else stream  # at call time: stderr may be replaced
        isatty = getattr(self.stream, "isatty", None)
        self.tty = bool(isatty and isatty())
        self.every = every
        self._next = 0.0
        self._bar: Any = None  # a rich.progress.Progress while a phase is drawn
        self._task: Any = None

    def __call__(self, event: Any) -> None:
        if isinstance(event, PhaseStarted):
            self._line(f"phase {event.name}: {event.path.get('kind', '?')}, {_duration(event.duration)}")
            if self.tty:
                self._start_bar(event.name, event.duration)
        elif isinstance(event, Notice):
            self._line(f"{event.level}: {event.message}")
        elif isinstance(event, Progress):
            self._progress(event)
        elif isinstance(event, Finished):
            self.close()
            self._line(f"session {event.status}" + (f": {event.reason}" if event.reason else ""))

    def _progress(self, event: Progress) -> None:
        if self._bar is not None:  # one line of 80 columns: the bar, then what can go wrong
            self._bar.update(self._task, completed=event.phase_fraction, rates=_short(event), refresh=True)
        elif not self.tty and event.t >= self._next:
            self._next = event.t + self.every
            rates = (
                f"t={event.t:6.1f} s  enc {event.encoder_rate:4.1f} Hz  cam {event.camera_rate:4.1f} Hz  "
                f"missing {event.missing_poses}  late {event.late_ticks}  link faults {event.link_faults}  "
                f"marker {event.marker}"
            )
            line = f"{event.phase:<14} {event.phase_fraction * 100:5.1f}%  {rates}"
            print(line, file=self.stream, flush=True)

    def _start_bar(self, phase: str, duration: float) -> None:
        from rich.console import Console
        from rich.progress import BarColumn, Progress, TaskProgressColumn, TextColumn

        self.close()
        console = Console(file=self.stream, force_terminal=True, highlight=False)
        self._bar = Progress(
            TextColumn("{task.description:<14}"),
            BarColumn(bar_width=20),
            TaskProgressColumn(),
            TextColumn("{task.fields[rates]}", markup=False),
            console=console,
            auto_refresh=False,
        )
        total = 1.0 if math.isfinite(duration) and duration > 0 else None  # an operator phase: no end
        self._task = self._bar.add_task(phase, total=total, rates="")
        self._bar.start()

    def close(self) -> None:
        """Leave the bar's last state on the terminal and stop drawing it."""
        if self._bar is not None:
            self._bar.refresh()
            self._bar.stop()
            self._bar = None

    def _line(self, text: str) -> None:
        if self._bar is not None:
            self._bar.console.print(f"labtool: {text}", markup=False, highlight=False)
        else:
            print(f"labtool: {text}", file=self.stream, flush=True)


def _short(event: Progress) -> str:
    """The rates beside the bar; drops, late ticks and link faults only once there are some."""
    text = f"t {event.t:.0f} s  enc {event.encoder_rate:.0f} Hz  cam {event.camera_rate:.0f} Hz"
    for count, what in (
        (event.missing_poses, "missing"),
        (event.late_ticks, "late"),
        (event.link_faults, "faults"),
    ):
        if count:
            text += f"  {what} {count}"
    return text + f"  marker {event.marker}"


def video_line(video: dict[str, Any]) -> str:
    """What the run kept of the camera's frames, in one line."""
    if not video.get("file"):
        return "video: no frame was recorded" + (f" ({video['stopped']})" if video.get("stopped") else "")
    kind = "lossless" if video.get("lossless") else "lossy"
    text = f"video: {video['frames']} frames in {video['file']} ({video['codec']}, {kind})"
    if video.get("dropped"):
        text += f", {video['dropped']} dropped while the encoder was behind"
    if video.get("stopped"):
        text += f"; stopped at {video.get('stopped_at') or 0:.1f} s: {video['stopped']}"
    return text


def _duration(seconds: float) -> str:
    return f"{seconds:.0f} s" if math.isfinite(seconds) else "until the operator ends it"


def run(args: argparse.Namespace) -> int:
    with SignalGuard() as guard:
        return _run(args, guard)


def _run(args: argparse.Namespace, guard: SignalGuard) -> int:
    profile = profile_from(args)
    simulated = args.robot == "mock"
    if not simulated and not profile.has_driver:
        raise BadInput(no_driver(profile))
    if args.realtime and not simulated:
        raise BadInput(
            "--realtime and --fast choose how the simulated robot runs: use them with --robot mock"
        )
    plans = path_plan_from(args).plans(profile)  # the shared path options, checked
    drive, camera = _robot_first(args, profile, simulated)
    request = RunRequest(
        plans=plans,
        profile=profile,
        rig=RigSpec(
            robot=args.robot,
            camera=camera,
            realtime=args.realtime,
            seed=args.seed,
            true=args.true,
            slip=args.slip,
            fault_rate=args.fault_rate,
            baud=args.baud,
            rtscts=args.rtscts,
            log_wire=args.log_wire,
            calibration=args.calibration,
            marker=args.marker,
            marker_height=args.marker_height,
            image_size=args.image_size,
        ),
        options=RunOptions(drive=drive, horizon=args.horizon, marker_timeout=args.marker_timeout),
        path_kind=args.path,
        component="run",
        out=args.out,
        record_video=args.record_video,
    )
    printer = ProgressPrinter()
    try:
        with LabRun(request) as lab, guard.running(lab):
            lab.subscribe(printer)
            started = time.perf_counter()
            outcome = lab.run()
    finally:
        printer.close()
    print(
        f"labtool: saved {outcome.folder} ({outcome.status}) in {time.perf_counter() - started:.1f} s wall",
        file=sys.stderr,
    )
    if lab.recorder.video is not None:
        print(f"labtool: {video_line(lab.recorder.video.record())}", file=sys.stderr)
    if outcome.error is not None:
        print(f"labtool: {outcome.error}", file=sys.stderr)
        return outcome.exit_code
    if guard.received is not None:  # came as the run was ending: saved complete, no estimate
        raise guard.received[1]
    return _report(outcome.folder, args.json)


def _robot_first(args: argparse.Namespace, profile: RobotProfile, simulated: bool) -> tuple[str, str]:
    """The drive mode and the camera, with a real robot's port looked at before anything else.

    A port that does not answer is what the operator must fix first -- not the camera the
    simulated lab would have used -- and the same look at the robot tells whether its firmware
    takes the position targets of `--drive horizon`, the default on a real robot.
    """
    if simulated:
        return args.drive or "speed", args.camera or "sim"
    probe = probe_robot(args.robot, baud=args.baud, profile=profile, rtscts=args.rtscts)
    if args.drive is None and not probe.position_targets:
        print(
            f"labtool: {args.robot}: the firmware refuses position targets (C): driving with "
            "--drive speed, which cannot stop the robot if this computer dies",
            file=sys.stderr,
        )
    if args.camera in (None, "sim"):
        raise BadInput(
            f"{args.robot} answers ({probe.firmware}), but a real robot needs the real camera: give "
            "--camera (0, /dev/video0, a video file or an image folder) and --calibration camera.json"
        )
    return args.drive or probe.drive, args.camera


def _report(folder: Path, as_json: bool) -> int:
    """Estimate and validate the fresh session, as `labtool estimate` would."""
    from labtool.commands.estimate import publish
    from labtool.estimation import estimate_session
    from labtool.session.reader import load

    data = load(folder)
    return publish(estimate_session(data), folder, as_json=as_json, truth=data.truth)
