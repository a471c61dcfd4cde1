"""Ground truth for the simulated lab: a differential-drive robot on a flat floor.

This is an independent implementation of the kinematics: it does not import
`labtool`, so tests that estimate on simulated data check labtool against
something it did not write. The wheels respond like a Khepera II's speed loop
(first-order lag, acceleration-limited), encoders are quantised signed 32-bit
counters that roll over, and the wheels may slip (a random walk in wheel travel
whose variance grows with the distance rolled). The body may also slide sideways
(`set_lateral_speed`): what no differential drive does by itself, but a robot
pushed, on a slope, on castors or on mecanum wheels does, and what labtool
must name rather than fit.

Time only moves when a caller asks for it (`advance_to`), so the same world
runs far faster than real time under a simulated clock and in step with the
wall clock when its driver advances it to `time.monotonic()`.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

_INT32 = 2**32
_INT32_MAX = 2**31 - 1


def wrap_int32(value: int) -> int:
    """The value a signed 32-bit hardware counter shows for an unbounded count."""
    return (int(value) + 2**31) % _INT32 - 2**31


def wrap_angle(theta: float) -> float:
    """An angle on (-pi, pi], the branch a camera tracker reports."""
    wrapped = math.atan2(math.sin(theta), math.cos(theta))
    return math.pi if wrapped == -math.pi else wrapped


@dataclass
class WorldParams:
    """True physical parameters of the simulated robot (SI units).

    Defaults differ from the Khepera II nominal values (8 mm, 8 mm, 53 mm) by
    about 1-2 %, as a real robot's do.
    """

    r_right: float = 0.00795
    r_left: float = 0.00803
    wheelbase: float = 0.0542
    ticks_per_rev: float = 600  # any positive number: a gearbox makes it 2796.8
    tau: float = 0.03
    max_accel: float = 60.0
    slip: float = 0.0

    def __post_init__(self) -> None:
        if min(self.r_right, self.r_left, self.wheelbase) <= 0:
            raise ValueError("wheel radii and wheelbase must be positive")
        if self.ticks_per_rev <= 0 or self.tau < 0 or self.max_accel <= 0 or self.slip < 0:
            raise ValueError("ticks_per_rev and max_accel must be positive, tau and slip >= 0")


class _Wheel:
    """One wheel's drive: speed mode (lagged, acceleration-limited) or position mode (trapezoid)."""

    __slots__ = ("accel", "angle", "max_speed", "mode", "speed", "target_angle", "target_speed")

    def __init__(self) -> None:
        self.angle = 0.0  # encoder shaft angle, rad (continuous)
        self.speed = 0.0  # rad/s
        self.mode = "speed"
        self.target_speed = 0.0
        self.target_angle = 0.0
        self.max_speed = 0.0
        self.accel = 0.0

    def step_speeds(self, n: int, dt: float, tau: float, max_accel: float) -> np.ndarray:
        """Angles travelled in each of n steps; updates the wheel's state."""
        out = np.empty(n)
        w = self.speed
        if self.mode == "speed":
            target = self.target_speed
            dw_max = max_accel * dt
            gain = dt / tau if tau > dt else 1.0  # first-order lag, exact enough at 1 kHz
            for i in range(n):
                dw = (target - w) * gain
                if dw > dw_max:
                    dw = dw_max
                elif dw < -dw_max:
                    dw = -dw_max
                w_new = w + dw
                out[i] = 0.5 * (w + w_new) * dt
                w = w_new
            self.speed = w
            self.angle += float(out.sum())
            return out
        # Position mode: speed follows sqrt(2 a d) toward the target, capped at max_speed.
        angle = self.angle
        target = self.target_angle
        acc = min(self.accel, max_accel)
        dw_max = acc * dt
        vmax = self.max_speed
        for i in range(n):
            d = target - angle
            v_des = math.copysign(min(vmax, math.sqrt(2.0 * acc * abs(d))), d)
            dw = v_des - w
            if dw > dw_max:
                dw = dw_max
            elif dw < -dw_max:
                dw = -dw_max
            w_new = w + dw
            step = 0.5 * (w + w_new) * dt
            if (d > 0 and step > d) or (d < 0 and step < d):
                step = d
                w_new = 0.0
            out[i] = step
            angle += step
            w = w_new
        self.speed = w
        self.angle = angle
        return out


class World:
    """The true state of one robot, integrated at `rate_hz` up to the time a caller asks for."""

    def __init__(
        self,
        params: WorldParams | None = None,
        *,
        seed: int | None = None,
        pose0: tuple[float, float, float] = (0.0, 0.0, 0.0),
        rate_hz: float = 1000.0,
        t0: float = 0.0,
    ) -> None:
        if rate_hz < 1000.0:
            raise ValueError("the ground truth is integrated at 1 kHz or faster")
        self.params = params or WorldParams()
        self._dt = 1.0 / rate_hz
        self._t = float(t0)
        self._x, self._y, self._theta = (float(v) for v in pose0)
        self._left = _Wheel()
        self._right = _Wheel()
        self._offset_left = 0
        self._offset_right = 0
        self._rng = np.random.default_rng(seed)
        self._lateral = 0.0  # m/s: the body's speed to its left, beyond what its wheels do
        self.history = 2.0  # seconds of past poses kept for pose_at()
        self._history: deque[np.ndarray] = deque()
        self._history_origin: tuple[float, ...] = (self._t, self._x, self._y, self._theta)

    @property
    def t(self) -> float:
        return self._t

    @property
    def dt(self) -> float:
        return self._dt

    def advance_to(self, t: float) -> None:
        """Integrate in steps of 1/rate_hz, and a last shorter step so that the world reaches t exactly."""
        span = float(t) - self._t
        if span <= 1e-12:
            return
        n = math.floor(span / self._dt + 1e-9)
        rest = span - n * self._dt
        if rest < 1e-12:
            rest = 0.0
        d_left, d_right = self._wheel_steps(n, rest)
        step_ends = self._t + self._dt * np.arange(1, n + 1)
        if rest:
            step_ends = np.append(step_ends, float(t))
        self._integrate(d_left, d_right, step_ends, np.diff(step_ends, prepend=self._t))
        self._t = float(t)

    def _wheel_steps(self, n: int, rest: float) -> tuple[np.ndarray, np.ndarray]:
        p = self.params
        parts = []
        for wheel in (self._left, self._right):
            steps = wheel.step_speeds(n, self._dt, p.tau, p.max_accel) if n else np.empty(0)
            if rest:
                steps = np.concatenate((steps, wheel.step_speeds(1, rest, p.tau, p.max_accel)))
            parts.append(steps)
        return parts[0], parts[1]

    def _integrate(
        self, d_left: np.ndarray, d_right: np.ndarray, step_ends: np.ndarray, durations: np.ndarray
    ) -> None:
        """Exact arc update of the pose from per-step wheel angles (plus slip and sideways sliding)."""
        p = self.params
        n = d_left.size
        travel_left = p.r_left * d_left
        travel_right = p.r_right * d_right
        if p.slip > 0:
            noise = self._rng.standard_normal((2, n))
            travel_left = travel_left + p.slip * np.sqrt(np.abs(travel_left)) * noise[0]
            travel_right = travel_right + p.slip * np.sqrt(np.abs(travel_right)) * noise[1]
        ds = 0.5 * (travel_right + travel_left)
        dtheta = (travel_right - travel_left) / p.wheelbase
        theta_before = self._theta + np.concatenate(([0.0], np.cumsum(dtheta)[:-1]))
        half = 0.5 * dtheta
        chord = ds * np.sinc(half / np.pi)  # exact arc: ds * sin(h)/h
        heading = theta_before + half
        side = self._lateral * durations  # sideways, across the mid-step heading
        xs = self._x + np.cumsum(chord * np.cos(heading) - side * np.sin(heading))
        ys = self._y + np.cumsum(chord * np.sin(heading) + side * np.cos(heading))
        thetas = theta_before + dtheta
        self._remember(step_ends, xs, ys, thetas)
        self._x, self._y, self._theta = float(xs[-1]), float(ys[-1]), float(thetas[-1])

    def _remember(self, t: np.ndarray, x: np.ndarray, y: np.ndarray, theta: np.ndarray) -> None:
        """Keep the last `history` seconds of poses, for sensors that sample the past (a camera)."""
        self._history.append(np.column_stack([t, x, y, theta]))
        while len(self._history) > 1 and self._history[1][0, 0] < t[-1] - self.history:
            self._history_origin = tuple(self._history.popleft()[-1])

    def pose_at(self, t: float) -> tuple[float, float, float]:
        """The true pose at time t: advances the world if t is ahead, looks back in history if not.

        A simulated camera exposes its frame at its own times, which may fall
        inside an interval the robot's simulation has already integrated past;
        looking back keeps each frame's pose exact to the 1 kHz steps.
        """
        if t >= self._t:
            self.advance_to(t)
            return self.pose()
        if t < self._history_origin[0]:
            raise ValueError(f"t = {t:.3f} s is older than the {self.history:g} s of history kept")
        table = np.vstack([np.array(self._history_origin)[None, :], *self._history])
        return tuple(float(np.interp(t, table[:, 0], table[:, k])) for k in (1, 2, 3))  # type: ignore[return-value]

    def trace_since(self, t: float) -> np.ndarray:
        """The ground truth's steps (rows t, x, y, theta at 1/rate_hz) after `t`, from the history kept:
        what a sensor that sees every step reads (a gyro). Only the last `history` seconds are kept."""
        blocks = []
        for block in reversed(self._history):
            blocks.append(block[block[:, 0] > t])
            if block[0, 0] <= t:
                break
        return np.vstack(blocks[::-1]) if blocks else np.empty((0, 4))

    def set_wheel_speeds(self, left: float, right: float) -> None:
        for wheel, speed in ((self._left, left), (self._right, right)):
            wheel.mode = "speed"
            wheel.target_speed = float(speed)

    def stop(self) -> None:
        self.set_wheel_speeds(0.0, 0.0)

    def set_lateral_speed(self, speed: float) -> None:
        """Slide the body sideways (m/s, to its left) on top of what the wheels do, until told otherwise."""
        self._lateral = float(speed)

    def set_position_targets(self, left: float, right: float, max_speed: float, accel: float) -> None:
        if max_speed <= 0 or accel <= 0:
            raise ValueError("position mode needs a positive speed and acceleration")
        for wheel, target, offset in (
            (self._left, left, self._offset_left),
            (self._right, right, self._offset_right),
        ):
            wheel.mode = "position"
            # Targets are in the counter frame; convert to the shaft-angle frame.
            wheel.target_angle = float(target) - offset * self._rad_per_tick
            wheel.max_speed = float(max_speed)
            wheel.accel = float(accel)

    def position_reached(self) -> tuple[bool, bool]:
        tol = 0.5 * self._rad_per_tick
        return tuple(  # type: ignore[return-value]
            w.mode == "position" and abs(w.target_angle - w.angle) < tol and abs(w.speed) < 1e-6
            for w in (self._left, self._right)
        )

    @property
    def _rad_per_tick(self) -> float:
        return 2.0 * math.pi / self.params.ticks_per_rev

    def _raw_counts(self) -> tuple[int, int]:
        k = 1.0 / self._rad_per_tick
        return math.floor(self._left.angle * k), math.floor(self._right.angle * k)

    def counts(self) -> tuple[int, int]:
        raw_l, raw_r = self._raw_counts()
        return wrap_int32(raw_l + self._offset_left), wrap_int32(raw_r + self._offset_right)

    def set_counts(self, left: int, right: int) -> None:
        raw_l, raw_r = self._raw_counts()
        self._offset_left = int(left) - raw_l
        self._offset_right = int(right) - raw_r

    def wheel_speeds(self) -> tuple[float, float]:
        return self._left.speed, self._right.speed

    def wheel_angles(self) -> tuple[float, float]:
        """True continuous shaft angles (left, right), rad: the unquantised encoders."""
        return self._left.angle, self._right.angle

    def pose(self) -> tuple[float, float, float]:
        return self._x, self._y, self._theta

    def observe_pose(self, sigma_xy: float, sigma_theta: float) -> tuple[float, float, float]:
        nx, ny, nt = self._rng.standard_normal(3)
        return (
            self._x + sigma_xy * float(nx),
            self._y + sigma_xy * float(ny),
            wrap_angle(self._theta + sigma_theta * float(nt)),
        )
