"""The capture engine that the TUI and `labtool run` share: drive the robot, record everything, stop safely.

One loop on one injectable clock: every `period` seconds the robot's encoders
are read and the next wheel speeds are sent; between ticks the camera's frames
are tracked into poses. Everything is streamed to the session `Writer` (so a
crash loses at most a second) and to live subscribers (progress, the live RLS
estimate, the TUI's plots). With a `SimulatedClock`, a simulated robot and a
stepped simulated camera, the same loop runs far faster than real time.

Every way a run can end -- the end of the schedule, the operator, a signal,
the marker lost, the robot leaving the camera's view, a robot link failure, a
camera failure, a full disk -- goes through one place (`_finish`) that sends
`stop()` to the robot and finalises the session with its status and reason.

Drive modes. A real Khepera II has no command watchdog: a host that dies
outright leaves it driving at the last speed. `drive="speed"` sends speeds (D)
and relies on this process to stop the robot, which it does on every exit it
survives. `drive="horizon"` sends position targets (C) a short horizon ahead
of the counters instead, with the J profile's speed set to the wanted wheel
speed: if the host dies the robot stops by itself within `horizon` seconds.
"""

from __future__ import annotations

import contextlib
import math
import threading
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from drivers.clock import Clock
from drivers.robot import PositionControl, Robot, RobotLinkError
from labtool.capture.follower import PathFollower
from labtool.capture.pose_feed import PoseFeed
from labtool.errors import CameraFailure, Interrupted, LabtoolError, RobotFailure, SessionWriteError
from labtool.kinematics.profiles import RobotProfile
from labtool.planning.arena import Arena
from labtool.planning.choice import PhasePlan
from labtool.planning.paths import SpeedSchedule, check_path, slew
from labtool.session.events import (
    CommandSent,
    EncoderSample,
    Event,
    Finished,
    PhaseEnded,
    PhaseStarted,
    PoseSample,
    Progress,
    Subscriber,
)
from labtool.session.writer import Writer
from labtool.vision.tracker import TrackResult

DRIVE_MODES = ("speed", "horizon")


# --------------------------------------------------------------------------- configuration and outcome


@dataclass
class RunConfig:
    phases: Sequence[PhasePlan]
    period: float = 0.06
    marker_timeout: float = 2.0
    first_pose_timeout: float = 5.0
    arena: Arena | None = None
    arena_margin: float | None = None
    drive: str = "speed"
    horizon: float = 0.5
    settle: float = 0.3  # s at rest recorded before each phase
    progress_every: float = 1.0
    reset_counters: bool = True

    def __post_init__(self) -> None:
        if not self.phases:
            raise ValueError("a run needs at least one phase")
        if self.drive not in DRIVE_MODES:
            raise ValueError(f"drive must be one of {DRIVE_MODES}")
        if self.period <= 0 or self.horizon <= self.period:
            raise ValueError("the period must be positive and the horizon longer than the period")


@dataclass(frozen=True)
class RunOutcome:
    status: str  # complete | aborted
    reason: str | None
    folder: Path
    exit_code: int
    error: LabtoolError | None = None


class _Stop(Exception):
    """Ends the run: `reason` goes into the manifest, `error` decides the exit code."""

    def __init__(self, reason: str, error: LabtoolError | None = None) -> None:
        super().__init__(reason)
        self.reason = reason
        self.error = error


# --------------------------------------------------------------------------- the engine


@dataclass
class _Counters:
    encoders: deque[float] = field(default_factory=lambda: deque(maxlen=64))
    poses: deque[float] = field(default_factory=lambda: deque(maxlen=64))
    missing: int = 0
    late: int = 0


class Experiment:
    """Runs one session: `run()` blocks (call it from a worker thread); `request_stop()` from anywhere."""

    def __init__(
        self,
        robot: Robot,
        feed: PoseFeed,
        writer: Writer,
        config: RunConfig,
        *,
        clock: Clock,
        profile: RobotProfile,
    ) -> None:
        self.robot = robot
        self.feed = feed
        self.writer = writer
        self.config = config
        self.clock = clock
        self.profile = profile
        self._subscribers: list[Subscriber] = []
        self._stop_request: str | None = None
        self._stop_lock = threading.Lock()
        self._t_start = 0.0
        self._last_ok: tuple[float, float, float, float] | None = None  # t, x, y, theta
        self._last_status = "missing"
        self._counts = _Counters()
        self._phase_name = ""
        self._phase_t0 = 0.0
        self._phase_duration = 0.0
        self._next_progress = 0.0
        self._command = (0.0, 0.0)
        self._max_step = profile.max_accel / profile.speed_unit * config.period
        self._previous_reading: tuple[int, int] | None = None
        if config.drive == "horizon" and not isinstance(robot, PositionControl):
            raise ValueError("this robot has no position-target command: use drive='speed'")

    # -- public
    def subscribe(self, callback: Subscriber) -> None:
        self._subscribers.append(callback)

    def request_stop(self, reason: str = "stopped by the operator") -> None:
        """Thread- and signal-safe: the loop notices at its next tick and stops the robot."""
        with self._stop_lock:
            if self._stop_request is None:
                self._stop_request = reason

    @property
    def t_start(self) -> float:
        """The clock's reading at session time 0 (a simulated world's time is on the clock)."""
        return self._t_start

    def now(self) -> float:
        """Session time (s)."""
        return self.clock.now() - self._t_start

    def run(self) -> RunOutcome:
        self._t_start = self.clock.now()
        self.writer.event(0.0, "run_start", drive=self.config.drive, period=self.config.period)
        try:
            self._prepare()
            for plan in self.config.phases:
                self._run_phase(plan)
        except _Stop as stop:
            return self._finish("aborted", stop.reason, stop.error)
        except KeyboardInterrupt:
            return self._finish("aborted", "interrupted (Ctrl-C)", Interrupted("interrupted by the operator"))
        except RobotLinkError as exc:
            return self._finish("aborted", str(exc), RobotFailure(str(exc)))
        except SessionWriteError as exc:
            return self._finish("aborted", str(exc), exc)
        except LabtoolError as exc:
            return self._finish("aborted", str(exc), exc)
        return self._finish("complete", None, None)

    # -- phases
    def _prepare(self) -> None:
        identity = self.robot.version()
        self.writer.update_manifest(robot={**self.writer.manifest["robot"], "firmware": identity})
        if self.config.reset_counters:
            self.robot.reset_counters()
        self.robot.stop()
        deadline = self.now() + self.config.first_pose_timeout
        while self._last_ok is None:
            self._tick_robot()
            self._pump(self.now() + self.config.period)
            self._check_stop()
            if self.now() > deadline:
                raise _Stop(
                    f"the camera did not see the marker within {self.config.first_pose_timeout:g} s; check "
                    "that the robot is in view, its LEDs are on, and the camera calibration is the right one",
                    CameraFailure("marker not found before the start"),
                )

    def _run_phase(self, plan: PhasePlan) -> None:
        cfg = self.config
        self._settle(cfg.settle)
        if self._last_ok is None or self.now() - self._last_ok[0] > cfg.marker_timeout:
            raise _Stop(
                "the marker is not visible at the start of the phase", CameraFailure("marker not visible")
            )
        pose0 = self._last_ok[1:]
        schedule = plan.schedule
        follower = None
        if isinstance(schedule, SpeedSchedule):
            prediction = check_path(
                schedule,
                self.profile,
                arena=cfg.arena,
                pose0=pose0,
                margin=cfg.arena_margin,
                period=cfg.period,
            )
            if plan.follow:
                follower = PathFollower(prediction, self.profile)
        t0 = self.now()
        description = dict(schedule.description)
        self.writer.begin_phase(
            plan.name,
            t0,
            description,
            drive="closed-loop" if follower else "open-loop",
            command_mode=cfg.drive,
        )
        self._phase_name, self._phase_t0, self._phase_duration = plan.name, t0, schedule.duration
        self._emit(PhaseStarted(t0, plan.name, description, schedule.duration))
        tick = 0
        still = 0
        while True:
            due = t0 + tick * cfg.period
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
            behind = math.floor((self.now() - t0) / cfg.period)
            if behind >= next_tick + 1:
                self._counts.late += behind - next_tick
                next_tick = behind
            tick = next_tick
        t1 = self.now()
        self.writer.end_phase(t1)
        self._emit(PhaseEnded(t1, plan.name))

    def _settle(self, seconds: float) -> None:
        """Record the robot at rest for a moment (poses and counts that belong to no motion)."""
        end = self.now() + seconds
        while self.now() < end:
            self._pump(min(end, self.now() + self.config.period))
            self._tick_robot()
            self._check_stop()

    # -- one robot tick
    def _tick_robot(self) -> tuple[int, int]:
        reading = self.robot.read_encoders()
        t = reading.t - self._t_start
        self.writer.encoder(t, reading.left, reading.right, reading.rtt)
        self._counts.encoders.append(t)
        self._emit(EncoderSample(t, reading.left, reading.right, reading.rtt))
        counts = (reading.left, reading.right)
        self._maybe_progress(t)
        return counts

    def _robot_still(self, counts: tuple[int, int]) -> bool:
        previous, self._previous_reading = self._previous_reading, counts
        return previous == counts

    def _send(self, counts: tuple[int, int]) -> None:
        left, right = self._command
        t = self.now()
        if self.config.drive == "speed":
            sent = self.robot.set_speed(left, right)
        else:
            sent = self._send_horizon(counts, left, right)
        self.writer.command(t, sent[0], sent[1])
        self._emit(CommandSent(t, sent[0], sent[1]))

    def _send_horizon(self, counts: tuple[int, int], left: float, right: float) -> tuple[int, int]:
        """Targets `horizon` s ahead at the wanted speeds; the J speed caps how fast they are reached."""
        pulses = 100.0 * self.config.horizon  # one unit is a pulse per 10 ms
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
        pixels = (r.u_front, r.v_front, r.u_back, r.v_back)
        if r.ok:
            self.writer.pose(t, r.x, r.y, r.theta, "ok", pixels)
            self._last_ok = (t, r.x, r.y, r.theta)
            self._counts.poses.append(t)
        else:
            self.writer.pose(t, None, None, None, r.status, pixels)
            self._counts.missing += 1
        self._last_status = r.status
        self._emit(PoseSample(t, r.status, r.x, r.y, r.theta))
        arena = self.config.arena
        if r.ok and arena is not None and self._phase_name and arena.clearance(r.x, r.y)[0] < 0:
            raise _Stop(
                f"the robot left the camera's view at ({r.x:.2f}, {r.y:.2f}) m; drive a smaller path, "
                "start nearer the middle, or use closed-loop following",
            )

    # -- stops
    def _check_stop(self) -> None:
        with self._stop_lock:
            reason = self._stop_request
        if reason is not None:
            raise _Stop(reason, Interrupted(reason))
        if self._phase_name and self._last_ok is not None:
            lost_for = self.now() - self._last_ok[0]
            if lost_for > self.config.marker_timeout:
                raise _Stop(
                    f"the marker was lost for {lost_for:.1f} s (last seen at {self._last_ok[0]:.1f} s); "
                    "check the LEDs, the lighting and that the robot is in the camera's view",
                    CameraFailure("marker lost"),
                )

    def _finish(self, status: str, reason: str | None, error: LabtoolError | None) -> RunOutcome:
        t = self.now()
        stop_error = self._stop_robot()
        if stop_error is not None:
            reason = f"{reason}; and stopping the robot failed: {stop_error}" if reason else str(stop_error)
            status = "aborted"
            error = error or RobotFailure(str(stop_error))
        try:
            if status == "aborted":
                self.writer.event(t, "error" if error else "operator_stop", message=reason or "")
            self.writer.finish(status, reason=reason, t=t)
        except SessionWriteError as exc:
            error = error or exc
        except ValueError:
            pass  # already finished
        self.feed.close()
        self._emit(Finished(t, status, reason, self.writer.folder))
        code = 0 if error is None else error.exit_code
        return RunOutcome(status, reason, self.writer.folder, code, error)

    def _stop_robot(self) -> RobotLinkError | None:
        """stop() is retried by the driver; a failure here is reported, never swallowed."""
        try:
            self.robot.stop()
        except RobotLinkError as exc:
            return exc
        with contextlib.suppress(SessionWriteError, ValueError):
            t = self.now()
            self.writer.command(t, 0, 0)
            self.writer.event(t, "robot_stop")
        return None

    # -- subscribers
    def _emit(self, event: Event) -> None:
        for callback in list(self._subscribers):
            callback(event)

    def _maybe_progress(self, t: float) -> None:
        if t < self._next_progress:
            return
        self._next_progress = t + self.config.progress_every
        c = self._counts
        frac = 0.0
        if self._phase_name and math.isfinite(self._phase_duration) and self._phase_duration > 0:
            frac = min(1.0, (t - self._phase_t0) / self._phase_duration)
        stats = getattr(self.robot, "stats", None)
        faults = (
            sum(v for k, v in vars(stats).items() if isinstance(v, int) and k != "exchanges") if stats else 0
        )
        self._emit(
            Progress(
                t,
                self._phase_name or "setup",
                frac,
                _rate(c.encoders),
                _rate(c.poses),
                c.missing,
                c.late,
                faults,
                self._last_status,
            )
        )


def _rate(times: deque[float]) -> float:
    if len(times) < 2 or times[-1] <= times[0]:
        return 0.0
    return (len(times) - 1) / (times[-1] - times[0])
