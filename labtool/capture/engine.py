"""The capture engine that the TUI and `labtool run` share: drive the robot, emit everything, stop safely.

One loop on one injectable clock: every `period` seconds the robot's encoders
are read and the next wheel speeds are sent; between ticks the camera's frames
are tracked into poses. The engine writes nothing itself: it emits a run's
events -- `RunStarted` with the manifest, phases, encoder and pose samples,
commands, link faults, the final stop, `Finished` with the status -- to its
subscribers, in the spirit of Bluesky's RunEngine. The session recorder
(`labtool.capture.recording.SessionRecorder`, subscribed first by the run
facade) streams them to the folder, so a crash loses at most a second; the
progress printer, the live RLS estimate and the app's plots are subscribers
like it. With a `SimulatedClock`, a simulated robot and a stepped simulated
camera, the same loop runs far faster than real time.

Every way a run can end -- the end of the schedule, the operator, a signal,
the marker lost, the robot leaving the camera's view, a robot link failure, a
camera failure, a full disk, and an unexpected exception in the loop or in any
subscriber -- goes through one place (`_finish`) that sends `stop()` to the
robot and then emits the stop, so that the session is finalised with its
status and reason. An unexpected exception is re-raised after that: a bug
must not leave the robot driving, nor hide behind an `aborted` session.

Drive modes. A real Khepera II has no command watchdog: a host that dies
outright leaves it driving at the last speed. `drive="speed"` sends speeds (D)
and relies on this process to stop the robot, which it does on every exit it
survives. `drive="horizon"` sends position targets (C) a short horizon ahead
of the counters instead, with the J profile's speed set to the wanted wheel
speed: if the host dies the robot stops by itself within `horizon` seconds.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from drivers.clock import Clock
from drivers.robot import PositionControl, Robot
from labtool.capture.follower import PathFollower
from labtool.capture.pose_feed import PoseFeed
from labtool.errors import (
    BadInput,
    CameraFailure,
    Interrupted,
    LabtoolError,
    RobotFailure,
    SessionWriteError,
    device_error,
)
from labtool.kinematics.profiles import RobotProfile
from labtool.planning.arena import Arena
from labtool.planning.choice import PhasePlan
from labtool.planning.paths import check_path, planned_schedule, slew
from labtool.session.events import (
    CommandSent,
    EncoderSample,
    Event,
    Finished,
    LinkEvent,
    PhaseEnded,
    PhaseStarted,
    PoseSample,
    Progress,
    RobotStopped,
    RunStarted,
    Subscriber,
)
from labtool.vision.tracker import TrackResult

DRIVE_MODES = ("speed", "horizon")


# --------------------------------------------------------------------------- configuration and outcome


@dataclass(frozen=True)
class RunOptions:
    """How the engine drives: what `labtool run --drive/--horizon/--marker-timeout` set, and the app's
    defaults. One object, so that every front end carries every option to the engine."""

    drive: str = "speed"
    horizon: float = 0.5
    marker_timeout: float = 2.0
    period: float = 0.06
    first_pose_timeout: float = 5.0
    arena_margin: float | None = None
    settle: float = 0.3  # s at rest recorded before each phase
    progress_every: float = 1.0
    reset_counters: bool = True

    def __post_init__(self) -> None:
        if self.drive not in DRIVE_MODES:
            raise BadInput(f"--drive must be one of {', '.join(DRIVE_MODES)}")
        if not self.period > 0:
            raise BadInput("the robot period must be positive")
        if not self.horizon > self.period:
            raise BadInput(
                f"--horizon ({self.horizon:g} s) must be longer than the robot period ({self.period:g} s)"
            )
        if not self.marker_timeout > 0:
            raise BadInput("--marker-timeout must be positive")
        if not self.first_pose_timeout > 0:
            raise BadInput("the time allowed to find the marker must be positive")


@dataclass(frozen=True)
class RunConfig:
    phases: Sequence[PhasePlan]
    arena: Arena | None = None
    options: RunOptions = field(default_factory=RunOptions)

    def __post_init__(self) -> None:
        if not self.phases:
            raise ValueError("a run needs at least one phase")


@dataclass(frozen=True)
class RunOutcome:
    status: str  # complete | aborted
    reason: str | None
    folder: Path
    exit_code: int
    error: LabtoolError | None = None


class LinkSource(Protocol):
    """Where the robot link's recovered faults wait for the engine (`labtool.capture.link_log`)."""

    def drain(self) -> list[tuple[float, str, str]]: ...


class _Stop(Exception):
    """Ends the run: `reason` goes into the manifest, `error` decides the exit code."""

    def __init__(self, reason: str, error: LabtoolError | None = None) -> None:
        super().__init__(reason)
        self.reason = reason
        self.error = error


def unexpected_reason(exc: BaseException) -> str:
    """The manifest's reason for a run ended by a bug: the exception's type, then its message."""
    message = str(exc).splitlines()[0] if str(exc) else ""
    return f"{type(exc).__name__}: {message}" if message else type(exc).__name__


# --------------------------------------------------------------------------- the engine


@dataclass
class _Counters:
    encoders: deque[float] = field(default_factory=lambda: deque(maxlen=64))
    poses: deque[float] = field(default_factory=lambda: deque(maxlen=64))
    missing: int = 0
    late: int = 0
    link: int = 0


class Experiment:
    """Runs one session: `run()` blocks (call it from a worker thread); `request_stop()` from anywhere.

    `manifest` is the session's description (robot, camera, software, simulation) that
    `RunStarted` carries, with the robot's firmware added once it has answered; `folder` is
    where the recorder keeps the session, named in `Finished` and the outcome.
    """

    def __init__(
        self,
        robot: Robot,
        feed: PoseFeed,
        config: RunConfig,
        *,
        clock: Clock,
        profile: RobotProfile,
        manifest: dict[str, Any],
        folder: Path,
        link: LinkSource | None = None,
    ) -> None:
        self.robot = robot
        self.feed = feed
        self.config = config
        self.options = config.options
        self.clock = clock
        self.profile = profile
        self.folder = folder
        self._manifest = manifest
        self._link = link
        self._subscribers: list[Subscriber] = []
        self._stop_request: tuple[str, LabtoolError] | None = None
        self._stop_lock = threading.Lock()
        self._t_start = 0.0
        self._origin: float | None = None  # the clock at session time 0, once run() began
        self._started = False
        self._late_error: BaseException | None = None  # raised by a subscriber during the finaliser
        self._write_error: SessionWriteError | None = None
        self._last_ok: tuple[float, float, float, float] | None = None  # t, x, y, theta
        self._last_status = "missing"
        self._counts = _Counters()
        self._phase_name = ""
        self._schedule: object = None  # the phase's schedule while it is driven
        self._phase_t0 = 0.0
        self._phase_duration = 0.0
        self._next_progress = 0.0
        self._command = (0.0, 0.0)
        self._max_step = profile.max_accel / profile.speed_unit * self.options.period
        self._previous_reading: tuple[int, int] | None = None
        if self.options.drive == "horizon" and not isinstance(robot, PositionControl):
            raise BadInput("this robot has no position-target command: use --drive speed")

    # -- public
    def subscribe(self, callback: Subscriber) -> None:
        self._subscribers.append(callback)

    def request_stop(
        self, reason: str = "stopped by the operator", error: LabtoolError | None = None
    ) -> None:
        """Thread- and signal-safe: the loop notices at its next tick and stops the robot.

        `error` decides the exit code (default `Interrupted`, 130); the first request wins.
        """
        with self._stop_lock:
            if self._stop_request is None:
                self._stop_request = (reason, error or Interrupted(reason))

    @property
    def t_start(self) -> float:
        """The clock's reading at session time 0 (a simulated world's time is on the clock)."""
        return self._t_start

    @property
    def origin(self) -> float | None:
        """The clock's reading at session time 0, None before `run()` (a frame source's stamps
        are on the clock: a frame at `origin + t` is at session time t)."""
        return self._origin

    def now(self) -> float:
        """Session time (s)."""
        return self.clock.now() - self._t_start

    def run(self) -> RunOutcome:
        """Drive every phase; every way out goes through `_finish`, and a bug is re-raised after it."""
        self._t_start = self.clock.now()
        self._origin = self._t_start
        try:
            self._start()
            self._prepare()
            for plan in self.config.phases:
                self._run_phase(plan)
        except _Stop as stop:
            outcome = self._finish("aborted", stop.reason, stop.error)
        except KeyboardInterrupt:
            outcome = self._finish(
                "aborted", "interrupted (Ctrl-C)", Interrupted("interrupted by the operator")
            )
        except Exception as exc:
            mapped = device_error(exc)  # a LabtoolError, or a driver's failure as one
            if mapped is None:
                self._finish("aborted", unexpected_reason(exc), None, failed=True)
                if self._late_error is not None:
                    exc.add_note(f"and while finishing the run: {unexpected_reason(self._late_error)}")
                raise
            outcome = self._finish("aborted", str(mapped), mapped)
        except BaseException as exc:  # SystemExit and the like: still stop the robot first
            self._finish("aborted", unexpected_reason(exc), None, failed=True)
            raise
        else:
            outcome = self._finish("complete", None, None)
        if self._late_error is not None:
            raise self._late_error
        return outcome

    # -- start and phases
    def _start(self) -> None:
        identity = self.robot.version()
        self._drain_link(self._emit)
        self._emit_start(identity, self._emit)

    def _emit_start(self, identity: str | None, emit: Subscriber) -> None:
        """`RunStarted`, once: at the start, or from the finaliser if the robot never answered."""
        self._started = True
        manifest = dict(self._manifest)
        if identity is not None:
            manifest["robot"] = {**manifest.get("robot", {}), "firmware": identity}
        emit(RunStarted(0.0, manifest, self.options.drive, self.options.period))

    def _prepare(self) -> None:
        if self.options.reset_counters:
            self.robot.reset_counters()
        self.robot.stop()
        self._drain_link(self._emit)
        deadline = self.now() + self.options.first_pose_timeout
        while self._last_ok is None:
            self._tick_robot()
            self._pump(self.now() + self.options.period)
            self._check_stop()
            if self.now() > deadline:
                raise _Stop(
                    f"the camera did not see the marker within {self.options.first_pose_timeout:g} s; check "
                    "that the robot is in view, its LEDs are on, and the camera calibration is the right one",
                    CameraFailure("marker not found before the start"),
                )

    def _run_phase(self, plan: PhasePlan) -> None:
        opts = self.options
        self._settle(opts.settle)
        if self._last_ok is None or self.now() - self._last_ok[0] > opts.marker_timeout:
            raise _Stop(
                "the marker is not visible at the start of the phase", CameraFailure("marker not visible")
            )
        pose0 = self._last_ok[1:]
        schedule = plan.schedule
        follower = None
        planned = planned_schedule(schedule)  # an operator-paced straight run: checked all the same
        if planned is not None:
            prediction = check_path(
                planned,
                self.profile,
                arena=self.config.arena,
                pose0=pose0,
                margin=opts.arena_margin,
                period=opts.period,
            )
            if plan.follow and planned is schedule:
                follower = PathFollower(prediction, self.profile)
        t0 = self.now()
        self._schedule = schedule
        self._phase_name, self._phase_t0, self._phase_duration = plan.name, t0, schedule.duration
        self._emit(
            PhaseStarted(
                t0,
                plan.name,
                dict(schedule.description),
                schedule.duration,
                drive="closed-loop" if follower else "open-loop",
                command_mode=opts.drive,
            )
        )
        tick = 0
        still = 0
        while True:
            due = t0 + tick * opts.period
            self._pump(due)
            self._check_stop()
            tau = self.now() - t0
            reading = self._tick_robot()
            running = tau < schedule.duration - 1e-9  # a tick on the end is past it
            if running:
                target = None
                if follower is not None and self._last_ok is not None:
                    target = follower.command(tau, self._last_ok[1:], self.now() - self._last_ok[0])
                if target is None:
                    target = schedule.at(tau)
            else:
                target = (0.0, 0.0)
            self._command = slew(target, self._command, self._max_step)
            self._send(reading)
            if not running and self._command == (0.0, 0.0):
                still = still + 1 if self._robot_still(reading) else 0
                if still >= 2 or tau > schedule.duration + 2.0:
                    break
            # Late ticks are skipped, not bunched: the period stays the period.
            next_tick = tick + 1
            behind = math.floor((self.now() - t0) / opts.period)
            if behind >= next_tick + 1:
                self._counts.late += behind - next_tick
                next_tick = behind
            tick = next_tick
        self._schedule = None
        self._emit(PhaseEnded(self.now(), plan.name))

    def _settle(self, seconds: float) -> None:
        """Record the robot at rest for a moment (poses and counts that belong to no motion)."""
        end = self.now() + seconds
        while self.now() < end:
            self._pump(min(end, self.now() + self.options.period))
            self._tick_robot()
            self._check_stop()

    # -- one robot tick
    def _tick_robot(self) -> tuple[int, int]:
        reading = self.robot.read_encoders()
        self._drain_link(self._emit)
        t = reading.t - self._t_start
        self._counts.encoders.append(t)
        self._emit(EncoderSample(t, reading.left, reading.right, reading.rtt))
        self._maybe_progress(t)
        return reading.left, reading.right

    def _robot_still(self, counts: tuple[int, int]) -> bool:
        previous, self._previous_reading = self._previous_reading, counts
        return previous == counts

    def _send(self, counts: tuple[int, int]) -> None:
        left, right = self._command
        t = self.now()
        if self.options.drive == "speed":
            sent = self.robot.set_speed(left, right)
        else:
            sent = self._send_horizon(counts, left, right)
        self._drain_link(self._emit)
        self._emit(CommandSent(t, sent[0], sent[1]))

    def _send_horizon(self, counts: tuple[int, int], left: float, right: float) -> tuple[int, int]:
        """Targets `horizon` s ahead at the wanted speeds; the J speed caps how fast they are reached."""
        pulses = 100.0 * self.options.horizon  # one unit is a pulse per 10 ms
        target_l = counts[0] + round(left * pulses)
        target_r = counts[1] + round(right * pulses)
        speed_l = max(1, math.ceil(abs(left)))
        speed_r = max(1, math.ceil(abs(right)))
        acc = 64  # the Khepera's default J acceleration
        robot = self.robot
        assert isinstance(robot, PositionControl)
        robot.set_profile(speed_l, acc, speed_r, acc)
        robot.set_position_targets(target_l, target_r)
        return round(left), round(right)

    def _drain_link(self, emit: Subscriber) -> None:
        """The link faults the driver reported during the last robot call, as `LinkEvent`s."""
        if self._link is None:
            return
        for t, kind, detail in self._link.drain():
            if kind != "resync":  # a barrier sent is the recovery, not a fault
                self._counts.link += 1
            emit(LinkEvent(max(0.0, t - self._t_start), kind, detail))

    # -- camera
    def _pump(self, until: float) -> None:
        try:
            results = self.feed.pump(until + self._t_start)
        except CameraFailure as exc:
            raise _Stop(str(exc), exc) from None
        for r in results:
            self._record_pose(r)
        if self.feed.ended:
            raise _Stop(
                "the camera stopped delivering frames (end of file or device gone)",
                CameraFailure("the camera stopped delivering frames; check its cable, or the video file"),
            )

    def _record_pose(self, r: TrackResult) -> None:
        t = r.t - self._t_start
        if t < 0:
            return  # exposed before the session started
        self._emit(PoseSample(t, r.status, r.x, r.y, r.theta, (r.u_front, r.v_front, r.u_back, r.v_back)))
        if r.ok:
            self._last_ok = (t, r.x, r.y, r.theta)
            self._counts.poses.append(t)
        else:
            self._counts.missing += 1
        self._last_status = r.status
        arena = self.config.arena
        if r.ok and arena is not None and self._phase_name and arena.clearance(r.x, r.y)[0] < 0:
            raise _Stop(
                f"the robot left the camera's view at ({r.x:.2f}, {r.y:.2f}) m; drive a smaller path, "
                "start nearer the middle, or use closed-loop following",
            )

    # -- stops
    def _check_stop(self) -> None:
        with self._stop_lock:
            request = self._stop_request
        if request is not None:
            raise _Stop(*request)
        # A phase that stands still for the operator (a taped run's wait, while the floor is marked
        # beside the robot) is not stopped for a marker out of sight: the robot goes nowhere.
        if self._phase_name and self._last_ok is not None and not getattr(self._schedule, "waiting", False):
            lost_for = self.now() - self._last_ok[0]
            if lost_for > self.options.marker_timeout:
                raise _Stop(
                    f"the marker was lost for {lost_for:.1f} s (last seen at {self._last_ok[0]:.1f} s); "
                    "check the LEDs, the lighting and that the robot is in the camera's view",
                    CameraFailure("marker lost"),
                )

    def _finish(
        self, status: str, reason: str | None, error: LabtoolError | None, *, failed: bool | None = None
    ) -> RunOutcome:
        """The one finaliser: stop the robot, then emit the stop to every subscriber, whatever they do.

        From here on a subscriber's exception no longer ends anything: each subscriber still gets
        every event; a `SessionWriteError` becomes the outcome's error if there is none, and any
        other exception is re-raised by `run()` once the session is finalised.
        """
        if not self._started:
            self._emit_start(None, self._deliver)
        stop_error = self._stop_robot()
        self._drain_link(self._deliver)
        t = self.now()
        if stop_error is not None:
            reason = f"{reason}; and stopping the robot failed: {stop_error}" if reason else str(stop_error)
            status = "aborted"
            error = error or stop_error
        else:
            self._deliver(CommandSent(t, 0, 0))
            self._deliver(RobotStopped(t))
        try:
            self.feed.close()
        except Exception as exc:  # a camera that fails to close must not keep the session open
            self._late_error = self._late_error or exc
        failed = error is not None if failed is None else failed
        self._deliver(Finished(t, status, reason, self.folder, failed, self._summary()))
        error = error or self._write_error
        code = 0 if error is None else error.exit_code
        return RunOutcome(status, reason, self.folder, code, error)

    def _stop_robot(self) -> LabtoolError | None:
        """stop() is retried by the driver; a failure here is reported, never swallowed."""
        try:
            self.robot.stop()
        except Exception as exc:
            mapped = device_error(exc)
            if mapped is None:
                self._late_error = self._late_error or exc
                mapped = RobotFailure(
                    f"stopping the robot failed ({unexpected_reason(exc)}); it may still be moving: "
                    "lift it or switch it off"
                )
            return mapped
        return None

    def _summary(self) -> dict[str, Any]:
        """The run's totals for the manifest: faults met, commands resent, barriers sent (a driver
        that does not count its barriers apart resynchronises before every resend)."""
        stats = getattr(self.robot, "stats", None)
        retries = int(getattr(stats, "retries", 0))
        resyncs = int(getattr(stats, "resyncs", retries))
        return {"link": {"faults": self._counts.link, "retries": retries, "resyncs": resyncs}}

    # -- subscribers
    def _emit(self, event: Event) -> None:
        """During the run: a subscriber's exception ends the run (through the finaliser)."""
        for callback in list(self._subscribers):
            callback(event)

    def _deliver(self, event: Event) -> None:
        """In the finaliser: every subscriber gets the event, whatever the others raise."""
        for callback in list(self._subscribers):
            try:
                callback(event)
            except SessionWriteError as exc:
                self._write_error = self._write_error or exc
            except BaseException as exc:
                self._late_error = self._late_error or exc

    def _maybe_progress(self, t: float) -> None:
        if t < self._next_progress:
            return
        self._next_progress = t + self.options.progress_every
        c = self._counts
        frac = 0.0
        if self._phase_name and math.isfinite(self._phase_duration) and self._phase_duration > 0:
            frac = min(1.0, (t - self._phase_t0) / self._phase_duration)
        self._emit(
            Progress(
                t,
                self._phase_name or "setup",
                frac,
                _rate(c.encoders),
                _rate(c.poses),
                c.missing,
                c.late,
                c.link,
                self._last_status,
            )
        )


def _rate(times: deque[float]) -> float:
    if len(times) < 2 or times[-1] <= times[0]:
        return 0.0
    return (len(times) - 1) / (times[-1] - times[0])
