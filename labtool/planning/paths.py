"""Paths as wheel-speed schedules in robot units, with their predicted trajectory and checks.

A path is what the robot is told to do, not what it does: the estimators use
the measured encoders, so a schedule only has to excite the parameters (turns
both ways, straight travel, varied curvature), stay inside the camera's view
and, for closed-loop paths, bring the robot back to where it started. Speeds
stay floats here and are rounded only at the driver: rounding first would turn
every slow speed into zero.

Every schedule can be predicted (dead reckoning of the commands with nominal
parameters, through the same slew-rate limit the engine applies) and checked
against the robot's speed and acceleration limits and the arena before the
robot moves.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from labtool.errors import BadInput
from labtool.kinematics.odometry import integrate
from labtool.kinematics.params import Params
from labtool.kinematics.profiles import RobotProfile
from labtool.planning.arena import Arena

PATH_KINDS = ("generic", "figure8", "circle", "square", "spin-and-line")
CLOSED_LOOP_KINDS = ("figure8", "circle", "square", "spin-and-line")
SQUARE_DIRECTIONS = ("ccw", "cw", "both")
# A still moment between the segments of square and spin-and-line: each segment starts and
# ends at rest, so the slew-rate ramps do not blend a line into a turn and the loop closes.
PAUSE = (0.3, 0.0, 0.0)
# Times are sums of periods: 1764 * 0.06 and the sum of the segments differ in the last bit,
# and a tick that lands on the end must count as past it.
_EPS = 1e-9


class PathRejected(BadInput):
    """A path that the robot cannot or must not drive; the message says why and what to change."""


@dataclass(frozen=True)
class SpeedSchedule:
    """Wheel-speed commands (left, right) in robot units at knot times since the phase start.

    Between knots the command is held (`hold=True`, for segments of constant
    curvature) or interpolated linearly (smooth paths).
    """

    kind: str
    t: np.ndarray
    left: np.ndarray
    right: np.ndarray
    duration: float
    hold: bool = True
    description: dict[str, Any] = field(default_factory=dict)

    def at(self, t: float) -> tuple[float, float]:
        """The command at time t since the phase start; zero outside the schedule."""
        if t >= self.duration - _EPS or t < 0:
            return 0.0, 0.0
        if self.hold:
            i = max(int(np.searchsorted(self.t, t, side="right")) - 1, 0)
            return float(self.left[i]), float(self.right[i])
        return float(np.interp(t, self.t, self.left)), float(np.interp(t, self.t, self.right))

    @property
    def closed_loop(self) -> bool:
        """A path that returns to its start (with nominal parameters)."""
        return self.kind in CLOSED_LOOP_KINDS

    @property
    def peak_units(self) -> float:
        return float(max(np.max(np.abs(self.left)), np.max(np.abs(self.right))))


class OperatorDrive:
    """The operator steers with the arrow keys; it quacks like a `SpeedSchedule` to the engine.

    Keys change the body speed and turn rate in steps; the command is held
    until the next key, and `stop()` zeroes it at once. Thread-safe: the TUI
    presses keys while the engine samples `at()`.
    """

    kind = "operator"
    hold = True
    closed_loop = False

    def __init__(self, profile: RobotProfile, *, speed_step: float = 0.02, turn_step: float = 0.4) -> None:
        self._profile = profile
        self._lock = threading.Lock()
        self.duration = math.inf  # until the operator ends the phase (finish())
        self._last_t = 0.0
        self.speed_step = speed_step
        self.turn_step = turn_step
        self.v = 0.0
        self.w = 0.0
        self.description: dict[str, Any] = {"kind": "operator"}

    def press(self, key: str) -> None:
        """'up', 'down', 'left', 'right', or 'space' (stop)."""
        with self._lock:
            if key == "up":
                self.v += self.speed_step
            elif key == "down":
                self.v -= self.speed_step
            elif key == "left":
                self.w += self.turn_step
            elif key == "right":
                self.w -= self.turn_step
            elif key in ("space", "stop"):
                self.v = self.w = 0.0
            else:
                raise ValueError(f"unknown key {key!r}")
            limit = self._profile.experiment_max_units
            left, right = wheel_units(self.v, self.w, self._profile.nominal, self._profile)
            scale = max(abs(left), abs(right)) / limit
            if scale > 1:
                self.v /= scale
                self.w /= scale

    def stop(self) -> None:
        self.press("stop")

    def finish(self) -> None:
        """End the phase now: the engine ramps the wheels down and goes on to the next phase."""
        with self._lock:
            self.v = self.w = 0.0
            if not math.isfinite(self.duration):
                self.duration = self._last_t

    @property
    def finished(self) -> bool:
        return math.isfinite(self.duration)

    def at(self, t: float) -> tuple[float, float]:
        with self._lock:
            self._last_t = max(self._last_t, t)
            if t >= self.duration:
                return 0.0, 0.0
            return wheel_units(self.v, self.w, self._profile.nominal, self._profile)


def planned_schedule(schedule: object) -> SpeedSchedule | None:
    """What of a phase's schedule can be predicted and checked before the robot moves: a schedule
    itself, the run of an operator-paced straight run (labtool/planning/taped.py), nothing of the
    arrow keys."""
    if isinstance(schedule, SpeedSchedule):
        return schedule
    planned = getattr(schedule, "planned", None)
    return planned if isinstance(planned, SpeedSchedule) else None


def wheel_units(v: float, w: float, params: Params, profile: RobotProfile) -> tuple[float, float]:
    """Body speed v (m/s), turn rate w (rad/s) -> (left, right) commands in robot units."""
    w_right = (v + 0.5 * w * params.wheelbase) / params.r_right
    w_left = (v - 0.5 * w * params.wheelbase) / params.r_left
    return w_left / profile.speed_unit, w_right / profile.speed_unit


# s: the longest phase a path may last, twice the longest session benchmarked (bench/speed.py);
# planning costs ~100 kB of memory per second of path, so without a ceiling a typo is gigabytes.
MAX_PHASE = 2 * 3600.0


def make_path(
    kind: str,
    duration: float,
    profile: RobotProfile,
    *,
    seed: int = 0,
    speed: float = 0.08,
    radius: float = 0.15,
    side: float = 0.4,
    direction: str = "ccw",
    bound: float = 0.45,
    period: float = 0.06,
) -> SpeedSchedule:
    """A schedule of about `duration` seconds for the named path kind, planned with nominal parameters.

    speed is the body speed (m/s), radius the turn radius of circle and
    figure8 (m), side the side of the square and the line of spin-and-line (m),
    bound the radius (m) around the start that a generic path stays within,
    period the engine's command period (s).
    Closed-loop paths are stretched to a whole number of laps, so that they end
    where they started: their duration is the nearest whole number of laps.
    """
    if not 0 < duration <= MAX_PHASE:
        raise BadInput(f"a path lasts more than 0 and at most {MAX_PHASE:g} s, not {duration:g} s")
    if kind not in PATH_KINDS:
        raise BadInput(f"unknown path '{kind}'; choose one of {', '.join(PATH_KINDS)}")
    if not speed > 0:
        raise BadInput(f"the path speed must be positive, not {speed:g} m/s")
    allowed = SQUARE_DIRECTIONS if kind == "square" else ("ccw", "cw")
    if direction not in allowed:
        raise BadInput(f"direction must be one of {', '.join(allowed)} for {kind}, not '{direction}'")
    nominal = profile.nominal
    sign = 1.0 if direction == "ccw" else -1.0
    description: dict[str, Any] = {"kind": kind, "speed": speed}
    if kind == "generic":
        t, left, right = _generic(duration, profile, seed=seed, speed=speed, bound=bound)
        description.update(seed=seed, bound=bound)
        return SpeedSchedule(kind, t, left, right, duration, hold=False, description=description)

    segments: list[tuple[float, float, float]]  # (seconds, v, w) of one lap
    if kind == "circle":
        segments = [(2 * math.pi * radius / speed, speed, sign * speed / radius)]
        description.update(radius=radius, direction=direction)
    elif kind == "figure8":
        lap = 2.0 * math.pi * radius / speed
        segments = [(lap, speed, sign * speed / radius), (lap, speed, -sign * speed / radius)]
        description.update(radius=radius, direction=direction)
    elif kind == "square":
        turn_rate = speed / nominal.wheelbase  # wheels at the cruise wheel speed, opposite
        quarter = 0.5 * math.pi / turn_rate

        def loop(s: float) -> list[tuple[float, float, float]]:
            return [(side / speed, speed, 0.0), PAUSE, (quarter, 0.0, s * turn_rate), PAUSE] * 4

        segments = loop(1.0) + loop(-1.0) if direction == "both" else loop(sign)
        description.update(side=side, direction=direction)
    else:  # spin-and-line: a full turn each way and a line out and back
        turn_rate = speed / nominal.wheelbase
        spin = 2.0 * math.pi / turn_rate
        line = side / speed
        segments = [(spin, 0.0, turn_rate), PAUSE, (line, speed, 0.0), PAUSE, (spin, 0.0, -turn_rate), PAUSE]
        segments += [(line, -speed, 0.0), PAUSE]
        description.update(side=side)
    # Segments last whole robot periods (speeds rescaled to keep distance and angle): the
    # engine changes the command only once a period, so a segment of 2.3 periods would turn
    # or roll a third of a period too far.
    segments = [_whole_periods(seg, period) for seg in segments]
    lap_time = sum(seg[0] for seg in segments)
    if lap_time > MAX_PHASE:
        raise BadInput(
            f"one lap of the {kind} path takes {lap_time:.0f} s at {speed:g} m/s, more than the "
            f"{MAX_PHASE:g} s a phase may last; raise the speed or make the path smaller"
        )
    laps = max(1, min(round(duration / lap_time), math.floor(MAX_PHASE / lap_time)))
    knots_t, knots_l, knots_r = [], [], []
    t = 0.0
    for _ in range(laps):
        for length, v, w in segments:
            left, right = wheel_units(v, w, nominal, profile)
            knots_t.append(t)
            knots_l.append(left)
            knots_r.append(right)
            t += length
    description["laps"] = laps
    return SpeedSchedule(
        kind, np.array(knots_t), np.array(knots_l), np.array(knots_r), t, hold=True, description=description
    )


def _whole_periods(segment: tuple[float, float, float], period: float) -> tuple[float, float, float]:
    length, v, w = segment
    n = max(1, round(length / period))
    scale = length / (n * period)
    return n * period, v * scale, w * scale


def _generic(
    duration: float, profile: RobotProfile, *, seed: int, speed: float, bound: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Smooth random wheel speeds that keep the robot within `bound` of its start.

    Turn rate: a few seeded sinusoids (zero mean, so it turns both ways);
    body speed: positive with some variation, so path length and turning are
    not proportional and step 1 of the paper is well conditioned. Past half
    the bound a homing term steers back toward the start.
    """
    rng = np.random.default_rng(seed)
    dt = 0.05
    t = np.arange(0.0, duration + dt, dt)
    v = np.full_like(t, speed)
    w_rand = np.zeros_like(t)
    w_max = speed / 0.1  # tightest turn: 10 cm radius
    for _ in range(3):
        v += 0.1 * speed * np.sin(2 * math.pi * rng.uniform(0.02, 0.12) * t + rng.uniform(0, 2 * math.pi))
        w_rand += w_max / 3 * np.sin(2 * math.pi * rng.uniform(0.03, 0.15) * t + rng.uniform(0, 2 * math.pi))
    w = np.empty_like(t)
    x = y = th = 0.0
    soft = 0.5 * bound
    for k in range(t.size):
        wk = w_rand[k]
        r = math.hypot(x, y)
        if r > soft:
            err = math.atan2(math.sin(math.atan2(-y, -x) - th), math.cos(math.atan2(-y, -x) - th))
            blend = min(1.0, (r - soft) / soft)
            wk = (1 - blend) * wk + blend * max(-w_max, min(w_max, 3.0 * err))
        w[k] = wk
        h = 0.5 * wk * dt
        chord = v[k] * dt * (math.sin(h) / h if h else 1.0)
        x += chord * math.cos(th + h)
        y += chord * math.sin(th + h)
        th += wk * dt
    left, right = wheel_units(v, w, profile.nominal, profile)  # type: ignore[arg-type]
    return t, np.asarray(left), np.asarray(right)


# --------------------------------------------------------------------------- prediction and checks


@dataclass(frozen=True)
class Prediction:
    """The trajectory a schedule gives with nominal parameters, from a start pose.

    `left`/`right` are the wheel angles (rad) the encoders would show, so a
    prediction can stand in for a session when comparing paths before driving.
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    left: np.ndarray
    right: np.ndarray
    command_left: np.ndarray
    command_right: np.ndarray

    @property
    def length(self) -> float:
        return float(np.sum(np.hypot(np.diff(self.x), np.diff(self.y))))

    @property
    def closure(self) -> float:
        """Distance between the end and the start (m)."""
        return float(math.hypot(self.x[-1] - self.x[0], self.y[-1] - self.y[0]))


def slew(
    target: tuple[float, float], current: tuple[float, float], max_step: float
) -> tuple[float, float]:
    """Move both wheel commands toward their targets by at most `max_step`: the acceleration limit.

    Both wheels are scaled by the same fraction, so a ramp from rest keeps the
    target's ratio of wheel speeds: the robot starts along the planned
    curvature instead of swerving while one wheel catches up.
    """
    d_left, d_right = target[0] - current[0], target[1] - current[1]
    biggest = max(abs(d_left), abs(d_right))
    frac = 1.0 if biggest <= max_step else max_step / biggest
    return current[0] + frac * d_left, current[1] + frac * d_right


def predict(
    schedule: SpeedSchedule | OperatorDrive,
    profile: RobotProfile,
    *,
    pose0: tuple[float, float, float] = (0.0, 0.0, 0.0),
    period: float = 0.06,
    params: Params | None = None,
    horizon: float | None = None,
) -> Prediction:
    """Dead-reckon the commands the engine would send every `period` s (slewed, held between ticks)."""
    params = params or profile.nominal
    duration = schedule.duration if math.isfinite(schedule.duration) else (horizon or 10.0)
    max_step = profile.max_accel / profile.speed_unit * period
    # Past the end the commands are zero, and the slew limit ramps the wheels down: include that.
    tail = math.ceil(profile.experiment_max_units / max_step) + 1
    n = math.ceil(duration / period) + 1 + tail
    t = np.arange(n) * period
    cl = np.empty(n)
    cr = np.empty(n)
    command = (0.0, 0.0)
    for k in range(n):
        command = slew(schedule.at(float(t[k])), command, max_step)
        cl[k], cr[k] = command
    # The command sent at t[k] holds until t[k+1].
    d_left = cl[:-1] * profile.speed_unit * period
    d_right = cr[:-1] * profile.speed_unit * period
    ds = 0.5 * (params.r_right * d_right + params.r_left * d_left)
    dtheta = params.alpha_right * d_right + params.alpha_left * d_left
    x, y, theta = integrate(ds, dtheta, pose0)
    wheel_l = np.concatenate(([0.0], np.cumsum(d_left)))
    wheel_r = np.concatenate(([0.0], np.cumsum(d_right)))
    return Prediction(t, x, y, theta, wheel_l, wheel_r, cl, cr)


def check_path(
    schedule: SpeedSchedule,
    profile: RobotProfile,
    *,
    arena: Arena | None = None,
    pose0: tuple[float, float, float] = (0.0, 0.0, 0.0),
    margin: float | None = None,
    period: float = 0.06,
) -> Prediction:
    """Refuse, before the robot moves, a path that breaks a speed limit or leaves the arena.

    Returns the prediction from `pose0` when the path is fine; raises
    `PathRejected` with the reason and what to change otherwise. The margin
    defaults to the robot's body radius plus 2 cm.
    """
    limit = profile.experiment_max_units
    if schedule.peak_units > limit + 1e-9:
        raise PathRejected(
            f"the {schedule.kind} path needs wheel speeds up to {schedule.peak_units:.1f} units, above the "
            f"calibration limit of {limit}; lower --speed or raise the turn radius"
        )
    if not _smooth_enough(schedule, profile):
        raise PathRejected(
            f"the {schedule.kind} path changes wheel speed faster than the robot's acceleration limit "
            f"({profile.max_accel / profile.speed_unit:.0f} units/s^2); lower --speed"
        )
    prediction = predict(schedule, profile, pose0=pose0, period=period)
    if arena is not None:
        margin = 0.5 * profile.body_diameter + 0.02 if margin is None else margin
        clearance = arena.clearance(prediction.x, prediction.y)
        if not arena.contains(pose0[0], pose0[1], margin)[0]:
            raise PathRejected(
                f"the robot starts at ({pose0[0]:.2f}, {pose0[1]:.2f}) m, within {margin * 100:.0f} cm "
                "of the edge of the camera's view; place it nearer the middle of the arena"
            )
        outside = clearance < margin
        if outside.any():
            k = int(np.argmax(outside))
            w, h = arena.size
            raise PathRejected(
                f"the {schedule.kind} path would leave the camera's view after {prediction.t[k]:.1f} s, at "
                f"({prediction.x[k]:.2f}, {prediction.y[k]:.2f}) m (arena {w:.2f} x {h:.2f} m, margin "
                f"{margin * 100:.0f} cm); use a smaller path (--radius/--side/--bound) or start nearer "
                "the middle"
            )
    return prediction


def _smooth_enough(schedule: SpeedSchedule, profile: RobotProfile) -> bool:
    """Held schedules step, and the engine's slew limit ramps the steps; smooth ones must not exceed it."""
    if schedule.hold or schedule.t.size < 2:
        return True
    dt = np.diff(schedule.t)
    rate = np.max(np.abs(np.concatenate([np.diff(schedule.left), np.diff(schedule.right)]) / np.tile(dt, 2)))
    return bool(rate <= profile.max_accel / profile.speed_unit * 1.0001)
