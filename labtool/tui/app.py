"""The Textual app: one guided experiment from camera calibration to a saved session, and its replay.

Structure (after harlequin and posting, docs/design.md): the screens only
show and ask; the device, engine and estimation work runs in thread workers
that never touch a widget and report back in typed messages
(`labtool.tui.messages`); the core (`labtool.capture.engine`, `labtool.session`,
`labtool.estimation`) knows nothing of Textual. Runs and replays belong to
the app, not to a screen, so the operator can look at any step while the
robot drives; Space or Escape on the Run step, the command palette, `q`, a
SIGTERM or a dropped SSH connection (SIGHUP) all stop the robot through one
`RunHandle` and wait for the engine to finalise the session. `q` during a run
stops the robot at once and then asks whether to leave the app.

A terminal too small for the layout shows a message instead, and then only the
keys that stop the robot (Space, Escape, `q`) act: a step key and `s` typed
blind must not start a run (`check_action`).
"""

from __future__ import annotations

import asyncio
import contextlib
import importlib
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, ClassVar

from textual import events, work
from textual.app import App, ScreenStackError, SystemCommand, UnknownModeError
from textual.binding import Binding, BindingType
from textual.screen import Screen

from labtool.capture.recording import DEFAULT_ROOT
from labtool.errors import Interrupted, LabtoolError
from labtool.kinematics.profiles import RobotProfile, load_profile
from labtool.planning.choice import DEMO_PLAN
from labtool.session.format import TAPE_PHASE
from labtool.session.reader import load
from labtool.session.writer import write_results
from labtool.tui.choices import PathChoice
from labtool.tui.messages import (
    EstimatesReady,
    RunBatch,
    RunEnded,
    RunStarted,
    TapedLengthSaved,
    TapedRunsRecorded,
    TrackerPreview,
    WorkFailed,
    app_words,
    failure_text,
)
from labtool.tui.run_model import RunModel
from labtool.tui.screens.base import MIN_SIZE, StepScreen
from labtool.tui.state import LabState, RunHandle
from labtool.tui.widgets.step_bar import STEP_NAMES, STEPS

if TYPE_CHECKING:
    from labtool.capture.run import LabRun
    from labtool.planning.choice import PhasePlan
    from labtool.planning.paths import OperatorDrive
    from labtool.planning.taped import TapedRun
    from labtool.tui.bridge import EngineBridge
    from labtool.tui.choices import CameraChoice, RobotChoice
    from labtool.tui.lab import TapedStamp

# Each step's screen, imported when the operator first goes there: the first screen must not wait
# for OpenCV, SciPy and the plots (bench/tui_startup.py); a thread warms them up meanwhile.
STEP_SCREENS = {
    "setup": "labtool.tui.screens.setup:SetupScreen",
    "camera": "labtool.tui.screens.calibration:CalibrationScreen",
    "path": "labtool.tui.screens.path:PathScreen",
    "run": "labtool.tui.screens.run:RunScreen",
    "results": "labtool.tui.screens.results:ResultsScreen",
    "sessions": "labtool.tui.screens.sessions:SessionsScreen",
}
WARM_UP = (
    "labtool.tui.lab",
    "labtool.tui.bridge",
    "labtool.session.playback",
    "labtool.planning.bound",
    "labtool.estimation.pipeline",
    "labtool.tui.screens.help",
    *(target.split(":")[0] for target in STEP_SCREENS.values()),
)

# What a key may still do behind the "too small" message: stop the robot (and quit, which stops it).
ALLOWED_WHEN_TOO_SMALL = frozenset({"stop_robot", "quit"})
SHUTDOWN_TIMEOUT = 20.0  # s to let the engine stop the robot and finalise before the app gives up waiting
EXIT_GRACE = 1.0  # s for Textual to restore the terminal after a signal, before the process just ends
DEMO_PATH: PathChoice = DEMO_PLAN  # the `make demo` experiment, as the headless demo runs it


class LabtoolApp(App[int]):
    CSS_PATH = "labtool.tcss"
    TITLE = "labtool"
    BINDINGS: ClassVar[list[BindingType]] = [
        *(Binding(str(k), f"goto('{name}')", label, show=False) for k, (name, label) in enumerate(STEPS, 1)),
        Binding("question_mark,f1", "help", "Help"),
        Binding("q", "quit", "Quit"),
    ]

    def __init__(
        self,
        *,
        demo: bool = False,
        sessions_root: Path = DEFAULT_ROOT,
        profile: RobotProfile | None = None,
        log: Path | None = None,
    ) -> None:
        super().__init__()
        self.log_file = log  # where OpenCV's and the devices' own messages go (labtool/tui/terminal.py)
        self.profile = profile or load_profile("khepera2")
        self.state = LabState(self.profile, Path(sessions_root))
        self.demo = demo
        if demo:
            self.state.path = replace(DEMO_PATH)
        self._handle: RunHandle | None = None
        self._drives: list[OperatorDrive] = []  # the run's hand-driven phases, in order
        self._tapes: list[TapedRun] = []  # the run's straight runs for the tape, in order
        self._tape_waiting = False  # whether one waited for `g` at the last batch (its keys shown)
        self.steps: dict[str, StepScreen] = {}  # the step screens created so far

    # -- start and stop
    def on_mount(self) -> None:
        for name in STEP_SCREENS:
            self.install_screen(self._screen_factory(name), name)
        self.push_screen("setup")
        self._check_size(self.size.width, self.size.height)
        self._install_signals()
        self.set_timer(1.0, self._warm_up)  # after the first paint: it would compete for the GIL
        if self.demo:
            self.call_after_refresh(self.steps["setup"].action_connect)  # type: ignore[attr-defined]

    def _screen_factory(self, name: str) -> Callable[[], StepScreen]:
        def create() -> StepScreen:
            module, cls = STEP_SCREENS[name].split(":")
            screen = getattr(importlib.import_module(module), cls)()
            self.steps[name] = screen
            return screen

        return create

    @work(thread=True, group="warm-up")
    def _warm_up(self) -> None:
        """Import what the next steps need while the operator reads the first one."""
        for module in WARM_UP:
            with contextlib.suppress(Exception):  # a broken module says so when a step imports it
                importlib.import_module(module)

    def on_unmount(self) -> None:
        if self._handle is not None:
            self._handle.stop("the app was closed")
        self._remove_signals()

    def _install_signals(self) -> None:
        """SIGHUP (the SSH connection dropped) and SIGTERM stop the robot and finalise, then exit."""
        with contextlib.suppress(RuntimeError, ValueError, NotImplementedError):
            loop = asyncio.get_running_loop()
            for sig in (signal.SIGHUP, signal.SIGTERM):
                loop.add_signal_handler(sig, self._on_signal, sig)

    def _remove_signals(self) -> None:
        with contextlib.suppress(RuntimeError, ValueError, NotImplementedError):
            loop = asyncio.get_running_loop()
            for sig in (signal.SIGHUP, signal.SIGTERM):
                loop.remove_signal_handler(sig)

    def _on_signal(self, sig: int) -> None:
        reason = f"stopped by {signal.Signals(sig).name}"
        if self._handle is not None:
            self._handle.stop(reason)  # at once, before anything else
        self._exit_after_signal(sig)
        self.run_worker(
            self._stop_and_exit(reason, return_code=128 + sig), group="shutdown", exclusive=True
        )

    def _exit_after_signal(self, sig: int) -> None:
        """Make sure the process ends once the run is finalised, even if the terminal is gone.

        After a hang-up Textual's own shutdown can block for ever writing to the dead terminal
        (its output queue fills and nobody drains it), so the process would stay, asleep, with
        SIGTERM handled by a loop that no longer turns. The robot is stopped and the session
        finalised by then; nothing is left to save, so the process leaves without the terminal.
        """
        handle = self._handle

        def watchdog() -> None:
            if handle is not None:
                handle.finished.wait(SHUTDOWN_TIMEOUT)
            time.sleep(EXIT_GRACE)
            os._exit(128 + sig)

        threading.Thread(target=watchdog, name="exit-after-signal", daemon=True).start()

    async def _stop_and_exit(self, reason: str, return_code: int = 0) -> None:
        handle = self._handle
        if handle is not None and self.state.run.active:
            handle.stop(reason)
            self.notify("stopping the robot and saving the session...", title="quit")
            deadline = time.monotonic() + SHUTDOWN_TIMEOUT
            while not handle.finished.is_set() and time.monotonic() < deadline:
                await asyncio.sleep(0.05)
        self.exit(return_code)

    async def action_quit(self) -> None:
        """Leave; during a run, stop the robot at once and ask first (a stray `q` must not end the app)."""
        if self._handle is None or not self.state.run.active:
            await self._stop_and_exit("stopped by the operator (quit)")
            return
        self._handle.stop("stopped by the operator (quit)")
        from labtool.tui.screens.quit import QuitScreen

        if not isinstance(self.screen, QuitScreen):
            self.push_screen(QuitScreen(replay=self.state.run.replay), self._quit_answered)

    def _quit_answered(self, leave: bool | None) -> None:
        if leave:
            reason = "stopped by the operator (quit)"
            self.run_worker(self._stop_and_exit(reason), group="shutdown", exclusive=True)

    def on_resize(self, event: events.Resize) -> None:
        self._check_size(event.size.width, event.size.height)

    @property
    def too_small(self) -> bool:
        return self.has_class("-too-small")

    def _check_size(self, width: int, height: int) -> None:
        small = width < MIN_SIZE[0] or height < MIN_SIZE[1]
        if small and not self.too_small:
            with contextlib.suppress(ScreenStackError):
                self.screen.set_focus(None)  # a hidden button must not take an Enter typed blind
        self.set_class(small, "-too-small")
        self.refresh_bindings()

    async def on_event(self, event: events.Event) -> None:
        """Behind the "too small" message a key reaches no widget: only Space/Escape (stop) and q act.

        The layout is hidden, not gone: a focused button would take an Enter, a radio set an
        arrow, a step's binding its letter -- all typed blind. So keys stop here. A key that
        arrives while the app closes (its screens already gone) is dropped: Textual's bindings
        would look for a screen and end the app in a ScreenStackError.
        """
        if isinstance(event, events.Key):
            try:
                screen = self.screen
            except (ScreenStackError, UnknownModeError):  # closing: a key typed meanwhile reaches nothing
                return
            if self.too_small and isinstance(screen, StepScreen):
                event.stop()
                if event.key in ("space", "escape"):
                    self.action_stop_robot()
                elif event.key in ("q", "ctrl+q"):
                    await self.action_quit()
                return
        await super().on_event(event)

    def check_action(self, action: str, parameters: tuple[object, ...]) -> bool | None:
        """Behind the "too small" message only stopping works; driving keys only in an operator phase."""
        if self.too_small and action not in ALLOWED_WHEN_TOO_SMALL:
            return False
        if action == "drive":
            return self.state.run.active and self._operator_drive() is not None
        if action == "end_phase":
            return self.state.run.active and (
                self._operator_drive() is not None or self.waiting_tape() is not None
            )
        if action == "go_taped":
            return self.state.run.active and self.waiting_tape() is not None
        if action == "start_run":
            return not self.state.run.active
        return True

    # -- navigation
    @property
    def current_step(self) -> str | None:
        for screen in reversed(self.screen_stack):
            if isinstance(screen, StepScreen):
                return screen.STEP
        return None

    def action_goto(self, step: str) -> None:
        while not isinstance(self.screen, StepScreen) and len(self.screen_stack) > 2:
            self.pop_screen()  # the help screen (or the palette) over a step
        if self.current_step != step:
            self.switch_screen(step)

    def action_next_step(self) -> None:
        self._step_by(+1)

    def action_previous_step(self) -> None:
        self._step_by(-1)

    def _step_by(self, delta: int) -> None:
        k = STEP_NAMES.index(self.current_step or "setup")
        self.action_goto(STEP_NAMES[max(0, min(len(STEP_NAMES) - 1, k + delta))])

    def action_help(self) -> None:
        from labtool.tui.screens.help import HelpScreen

        if not isinstance(self.screen, HelpScreen):
            self.push_screen(HelpScreen())

    def mark_done(self, step: str) -> None:
        self.state.done.add(step)

    def camera_changed(self) -> None:
        """A new camera profile changes the arena that paths are checked against."""
        self.state.path_ok = False

    def get_system_commands(self, screen: Screen) -> Iterable[SystemCommand]:
        """Every action by name (Ctrl+P), whichever step is shown: the palette goes to the step and acts."""
        yield from super().get_system_commands(screen)
        for k, (name, label) in enumerate(STEPS, 1):
            yield SystemCommand(
                f"Step {k}: {label}", f"go to the {label} step", lambda n=name: self.action_goto(n)
            )
        for title, help_, step, method, args in PALETTE_ACTIONS:
            yield SystemCommand(title, help_, lambda s=step, m=method, a=args: self.on_step(s, m, *a))
        yield SystemCommand("Start run", "drive the planned path and record a session", self.action_start_run)
        yield SystemCommand("Stop the robot", "stop the run (or replay) at once", self.action_stop_robot)
        yield SystemCommand(
            "Drive the taped run", "the straight run waiting for the tape (g on the Run step)",
            self.action_go_taped,
        )
        yield SystemCommand("Save results", "write results.json into the session", self.save_results)
        for fmt, label in (("ros-yaml", "ROS YAML"), ("mat", "MATLAB .mat"), ("report", "HTML report")):
            yield SystemCommand(
                f"Export {label}", f"write the {label} export into the session folder",
                lambda f=fmt: self.export_results(f),
            )
        yield SystemCommand("Help", "keys and what each step needs", self.action_help)

    def on_step(self, step: str, method: str, *args: object) -> None:
        """Go to `step` and call its screen's `method` once the screen is up (it may not exist yet)."""
        self.action_goto(step)

        def act() -> None:
            screen = self.steps.get(step)
            if screen is not None and screen.ready:
                getattr(screen, method)(*args)
            else:
                self.call_after_refresh(act)

        self.call_after_refresh(act)

    # -- failures
    def on_work_failed(self, message: WorkFailed) -> None:
        """Every worker's failure, once: a screen may show it in its own status line first, and the
        message bubbles on to here (a screen that also notified made every failure toast twice)."""
        self.report_failure(message)

    def report_failure(self, message: WorkFailed) -> None:
        self.notify(app_words(message.message), title=f"{message.what}: failed", severity="error", timeout=10)

    def on_tracker_preview(self, message: TrackerPreview) -> None:
        if message.result is not None and message.result.ok:
            self.state.last_pose = (message.result.x, message.result.y, message.result.theta)

    def start_pose(self) -> tuple[float, float, float]:
        """Where the robot is expected to start: the simulator's origin, or where the camera last saw it."""
        from labtool.tui.lab import arena_for

        if self.state.robot.simulated:
            return (0.0, 0.0, 0.0)
        if self.state.last_pose is not None:
            return self.state.last_pose
        arena = arena_for(self.state.camera, self.state.calibration)
        return (*arena.centre, 0.0) if arena is not None else (0.0, 0.0, 0.0)

    # -- runs and replays
    def action_stop_robot(self) -> None:
        if self._handle is not None and self.state.run.active:
            self._handle.stop("stopped by the operator")
            self.notify("stopping the robot", severity="warning", timeout=3)

    def _operator_drive(self) -> OperatorDrive | None:
        """The hand-driven phase that is going (or comes next), if the run has one."""
        return next((d for d in self._drives if not d.finished), None)

    def action_drive(self, key: str) -> None:
        drive = self._operator_drive() if self.state.run.active else None
        if drive is None:
            if self.state.run.active:
                self.notify("this phase follows its planned path: arrows steer operator phases", timeout=3)
            return
        drive.press(key)

    def action_end_phase(self) -> None:
        drive = self._operator_drive() if self.state.run.active else None
        if drive is not None:
            drive.finish()
            self.notify("ending the phase: the robot slows to a stop", timeout=3)
            return
        waiting = self.waiting_tape()
        if waiting is not None:
            waiting[1].finish()
            self.notify(f"taped run {waiting[0]} skipped", timeout=3)

    @property
    def taped_runs(self) -> list[TapedRun]:
        return self._tapes

    def waiting_tape(self) -> tuple[int, TapedRun] | None:
        """The taped run (1, 2, ...) standing still for the operator's `g`, if the run is at one."""
        if not self.state.run.active:
            return None
        return next(((k, t) for k, t in enumerate(self._tapes, 1) if t.waiting), None)

    def action_go_taped(self) -> None:
        """Drive the waiting taped run, once the camera sees the marker again: the operator who marked
        the floor beside the robot may still be over it, and a run out of sight stops at once."""
        waiting = self.waiting_tape()
        if waiting is None:
            return
        progress = self.state.run.progress
        if progress is None or progress.marker != "ok":
            self.notify(
                "the camera does not see the marker: step back from the robot, then press g again",
                severity="warning",
                timeout=5,
            )
            return
        k, tape = waiting
        if tape.go():
            self.notify(f"taped run {k}: driving {tape.metres:g} m straight", timeout=4)
        self.refresh_bindings()

    def action_start_run(self) -> None:
        from labtool.tui.lab import arena_for

        state = self.state
        if state.run.active:
            self.notify("a run is already going; Space stops it", severity="warning")
            return
        path = self.steps.get("path")
        problem = path.commit() if path is not None else None  # type: ignore[attr-defined]  # the form as typed
        if problem:
            self.report_failure(WorkFailed("run", problem))
            return
        if state.path_problem:
            self.report_failure(WorkFailed("run", f"the path is refused: {state.path_problem}"))
            return
        try:
            plans = state.path.plans(self.profile)
        except LabtoolError as exc:
            self.report_failure(WorkFailed("run", str(exc)))
            return
        from labtool.planning.paths import OperatorDrive
        from labtool.planning.taped import TapedRun

        self._drives = [p.schedule for p in plans if isinstance(p.schedule, OperatorDrive)]
        self._tapes = [p.schedule for p in plans if isinstance(p.schedule, TapedRun)]
        if (calibration := self.steps.get("camera")) is not None:
            calibration.action_stop_preview()  # type: ignore[attr-defined]  # the run needs the camera
        self._begin(RunModel(status="starting", arena=arena_for(state.camera, state.calibration)))
        handle = self._handle
        assert handle is not None
        robot = replace(state.robot)
        if self._drives and robot.simulated and not robot.realtime:
            # A person steers at the pace of the wall clock: the simulated robot must keep it too.
            robot.realtime = True
            self.notify("driving by hand: the simulated robot runs in real time", timeout=4)
        self.refresh_bindings()
        self._run_worker(handle, plans, robot, replace(state.camera), state.path.kind)

    def start_replay(self, folder: Path, speed: float | None) -> None:
        if self.state.run.active:
            self.notify("a run is going: stop it (Space on the Run step) before a replay", severity="warning")
            return
        self._begin(RunModel(folder=folder, replay=True, status="replaying"))
        handle = self._handle
        assert handle is not None
        self._replay_worker(handle, folder, speed)

    def _begin(self, model: RunModel) -> None:
        self._handle = RunHandle()
        self.state.run = model
        self.state.results = None
        self.state.series = None
        self.state.truth = None
        self.state.taped, self.state.taped_folder, self.state.taped_total = [], None, 0
        self.state.taped_error = None
        self.action_goto("run")
        self._redraw("run")

    def _bridge(self) -> EngineBridge:
        from labtool.tui.bridge import EngineBridge, LiveRls

        return EngineBridge(self.post_message, self.profile, live=LiveRls(self.profile))

    @work(thread=True, group="run")
    def _run_worker(
        self,
        handle: RunHandle,
        plans: list[PhasePlan],
        robot: RobotChoice,
        camera: CameraChoice,
        path_kind: str,
    ) -> None:
        from labtool.capture.engine import RunOptions
        from labtool.tui.lab import run_experiment

        bridge = self._bridge()
        folder: Path | None = None

        def started(lab: LabRun) -> None:
            nonlocal folder
            folder = lab.folder
            handle.attach(lab.request_stop)
            self.post_message(RunStarted(lab.folder))

        try:
            outcome = run_experiment(
                robot,
                camera,
                self.state.calibration,
                self.profile,
                plans,
                sessions_root=self.state.sessions_root,
                path_kind=path_kind,
                subscribers=[bridge],
                on_start=started,
                options=RunOptions(drive=robot.drive),
            )
        except Exception as exc:  # a failure ends the run on screen, with its sentence
            self.post_message(WorkFailed.of("run", exc))
            self.post_message(RunEnded(None, folder or Path(), "failed", failure_text(exc)))
            return
        finally:
            bridge.flush()
            handle.finished.set()
        self.post_message(RunEnded(outcome, outcome.folder, outcome.status, outcome.reason))
        if outcome.error is not None and outcome.reason and not isinstance(outcome.error, Interrupted):
            self.post_message(WorkFailed("run", outcome.reason))  # a stop asked for is no failure
        if any(p.name == TAPE_PHASE for p in plans):
            self._stamp_taped_runs(outcome.folder)
        self._estimate(outcome.folder)

    def _stamp_taped_runs(self, folder: Path) -> None:
        """On the run worker's thread: the taped runs' rests from the recorded counts, for the Run
        step to ask each length."""
        from labtool.tui.lab import taped_stamps

        try:
            stamps = taped_stamps(folder)
        except Exception as exc:
            self.post_message(WorkFailed.of("taped runs", exc))
            return
        self.post_message(TapedRunsRecorded(folder, stamps))

    @work(thread=True, group="run")
    def _replay_worker(self, handle: RunHandle, folder: Path, speed: float | None) -> None:
        from labtool.session.playback import Playback

        bridge = self._bridge()
        try:
            data = load(folder)
            playback = Playback(data, speed=speed)
            handle.attach(lambda reason: playback.stop())
            self.post_message(RunStarted(folder, replay=True))
            playback.run(bridge)
        except Exception as exc:
            self.post_message(WorkFailed.of("replay", exc))
            self.post_message(RunEnded(None, folder, "failed", failure_text(exc)))
            return
        finally:
            bridge.flush()
            handle.finished.set()
        self.post_message(RunEnded(None, folder, data.status, data.manifest.get("reason")))
        self._estimate(folder)

    def _estimate(self, folder: Path) -> None:
        """Estimation on the worker's thread, after the run: results.json is written into the session."""
        from labtool.tui.lab import analyse_session

        try:
            results, series, truth = analyse_session(folder)
        except Exception as exc:
            self.post_message(WorkFailed.of("estimation", exc))
            self.post_message(EstimatesReady(folder, {}, None))
            return
        self.post_message(EstimatesReady(folder, results, series, truth))

    def on_run_started(self, message: RunStarted) -> None:
        self.state.run.folder = message.folder
        if self.state.run.status == "starting":
            self.state.run.status = "recording"
        self._redraw("run")

    def on_run_batch(self, message: RunBatch) -> None:
        for notice in self.state.run.apply(message):
            severity = "error" if notice.level == "error" else "warning"
            self.notify(app_words(notice.message), severity=severity, timeout=8)
        waiting = self.waiting_tape() is not None
        if message.phases or message.finished or waiting != self._tape_waiting:
            self._tape_waiting = waiting
            self.refresh_bindings()  # the driving keys come and go with operator phases, g with a wait
        self._redraw("run")

    def on_run_ended(self, message: RunEnded) -> None:
        run = self.state.run
        stopped = self._handle is not None and self._handle.stop_reason
        if stopped and message.status == "aborted" and message.reason == stopped:
            self.notify(f"{message.reason}; the session is saved", title="stopped", timeout=6)
        if run.active or message.status == "failed":
            run.status = message.status
            run.reason = message.reason
        if message.status != "failed":
            self.state.estimating = True
            self.mark_done("run")
        self.refresh_bindings()
        self._redraw("run")
        self._redraw("results")

    def on_taped_runs_recorded(self, message: TapedRunsRecorded) -> None:
        state = self.state
        state.taped_folder, state.taped = message.folder, list(message.stamps)
        state.taped_total = len(message.stamps)
        if not message.stamps:
            self.notify("no taped run came to rest after driving: there is no length to measure", timeout=6)
        self._redraw("run")

    def save_taped_length(self, metres: str, std: str) -> None:
        """The length typed for the taped run asked, checked and added to its session in a worker."""
        state = self.state
        if not state.taped or state.taped_folder is None:
            return
        self._taped_worker(state.taped_folder, state.taped[0], metres, std)

    @work(thread=True, group="taped", exclusive=True)
    def _taped_worker(self, folder: Path, stamp: TapedStamp, metres: str, std: str) -> None:
        from labtool.tui.lab import save_taped_length

        try:
            distance = save_taped_length(folder, stamp, metres, std)
        except Exception as exc:
            self.post_message(TapedLengthSaved(stamp, None, failure_text(exc)))
            return
        self.post_message(TapedLengthSaved(stamp, distance, None))

    def on_taped_length_saved(self, message: TapedLengthSaved) -> None:
        state = self.state
        state.taped_error = message.error
        if message.distance is not None and state.taped and state.taped[0] == message.stamp:
            state.taped.pop(0)
            saved = f"{message.stamp.name}: {message.distance.metres:g} m saved in session.json"
            self.notify(saved, timeout=5)
        self._redraw("run")

    def on_estimates_ready(self, message: EstimatesReady) -> None:
        self.state.estimating = False
        if message.results:
            self.state.results = message.results
            self.state.results_folder = message.folder
            self.state.series = message.series
            self.state.truth = message.truth
            self.mark_done("results")
            if self.current_step == "run":  # the operator watched the run end: show what it gave
                if self.state.taped:  # the lengths first: the Run step asks them
                    self.notify(
                        "type each taped run's length on the Run step; the estimates are on Results (5)",
                        timeout=6,
                    )
                elif self.state.run.status == "complete" or self.state.run.replay:
                    self.action_goto("results")
                else:
                    self.notify("the estimates of what was recorded are on the Results step (5)", timeout=6)
        self._redraw("results")

    def _redraw(self, step: str) -> None:
        """Redraw a step's view if it is the one shown (the others redraw when they come back)."""
        try:
            screen = self.screen
        except ScreenStackError:  # a worker's message that arrives while the app shuts down
            return
        if isinstance(screen, StepScreen) and step == screen.STEP and screen.ready:
            screen.update_steps()
            screen.refresh_view()

    # -- results
    def save_results(self) -> None:
        state = self.state
        if not state.results or state.results_folder is None:
            self.notify("no results to save yet", severity="warning")
            return
        try:
            path = write_results(state.results_folder, state.results)
        except LabtoolError as exc:
            self.report_failure(WorkFailed("save", str(exc)))
            return
        self.notify(f"saved {path}")

    def export_results(self, fmt: str) -> None:
        state = self.state
        if state.results_folder is None:
            self.notify("no session to export yet", severity="warning")
            return
        self._export_worker(state.results_folder, fmt)

    @work(thread=True, group="export")
    def _export_worker(self, folder: Path, fmt: str) -> None:
        from labtool.tui.lab import export_session

        try:
            path = export_session(folder, fmt)
        except Exception as exc:
            self.post_message(WorkFailed.of("export", exc))
            return
        self.call_from_thread(self.notify, f"exported {path}")


def run_app(
    *, demo: bool = False, sessions_root: Path = DEFAULT_ROOT, profile: RobotProfile | None = None
) -> int:
    """Run the app on this terminal until the operator quits; the exit code for the shell.

    While it runs, what native libraries write to stderr goes to the app's log, not over the
    screen (labtool/tui/terminal.py).
    """
    from labtool.tui.terminal import keep_opencv_off_stdout, native_output_to_log

    keep_opencv_off_stdout()
    with native_output_to_log() as log:
        app = LabtoolApp(demo=demo, sessions_root=sessions_root, profile=profile, log=log)
        app.run()
    code = app.return_code or 0
    if code == 1 and log is not None:
        print(f"labtool: the app stopped on an unexpected error; the details are in {log}", file=sys.stderr)
    return code


# (title, help, step, the step screen's method, its arguments): the palette's actions on a step.
PALETTE_ACTIONS: tuple[tuple[str, str, str, str, tuple[object, ...]], ...] = (
    ("Connect the robot", "step 1: read the robot's firmware version", "setup", "action_connect", ()),
    ("Check the camera", "read one frame of the camera chosen in step 1", "setup", "action_check_camera", ()),
    ("Look for serial ports", "list the serial ports again", "setup", "action_refresh_ports", ()),
    (
        "Save the robot profile",
        "step 1: write the robot profile with the marker typed",
        "setup",
        "action_save_robot_profile",
        (),
    ),
    ("Capture a board view", "step 2: one view of the calibration board", "camera", "action_capture", ()),
    ("Load board images", "step 2: the board images of the folder typed", "camera", "action_load_views", ()),
    ("Solve the floor pose", "step 2: the board lying on the floor", "camera", "action_floor", ()),
    ("Save the camera profile", "step 2: write the profile named", "camera", "action_save_profile", ()),
    ("Load a camera profile", "step 2: read the profile named", "camera", "action_load_profile", ()),
    ("Tracker preview", "step 2: the marker on the floor map, on or off", "camera", "action_preview", ()),
    ("Open the chosen session", "step 6: its estimates at once", "sessions", "action_replay", ("at once",)),
    ("Replay the chosen session", "step 6: in real time", "sessions", "action_replay", ("1x",)),
    ("Replay the chosen session 10x", "step 6: ten times faster", "sessions", "action_replay", ("10x",)),
    ("Reload the sessions", "step 6: list the folder again", "sessions", "action_reload", ()),
)
