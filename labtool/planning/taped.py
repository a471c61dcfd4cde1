"""Straight runs for a tape measure: the one metric length a gyro lacks (docs/onboard.md).

A run goes from rest to rest, so that its two ends can be marked on the floor under the axle
midpoint and the tape laid between the marks. `measured_run` is the straight line itself (the
simulator's onboard sessions drive it too); `TapedRun` is the app's phase around it, paced by
the operator: the robot stands still until the operator, having marked the floor, says go.
"""

from __future__ import annotations

import math
import threading
from typing import TYPE_CHECKING, Any

import numpy as np

from labtool.errors import BadInput
from labtool.planning.paths import SpeedSchedule, wheel_units

if TYPE_CHECKING:
    from labtool.kinematics.profiles import RobotProfile

MAX_RUN = 20.0  # m: a tape's length, and far more than any lab floor holds
# s still after the operator's go and after the run: the run's stamps lie half a second inside
# each (labtool.session.distances.MARK), where the wheels must have stood still for 0.25 s.
REST = 1.0


def rest(duration: float) -> SpeedSchedule:
    zero = np.array([0.0])
    return SpeedSchedule("rest", zero, zero, zero, duration, hold=True, description={"kind": "rest"})


def measured_run(
    profile: RobotProfile, metres: float, speed: float, *, backward: bool = False
) -> SpeedSchedule:
    """Straight ahead (or back) for `metres` at `speed` (planned with nominal parameters, as the
    operator drives it); the engine's slew ramps take as much at the start as they give at the end."""
    if not 0 < metres <= MAX_RUN:
        raise BadInput(f"the measured run is longer than 0 and at most {MAX_RUN:g} m, not {metres:g} m")
    left, right = wheel_units(-speed if backward else speed, 0.0, profile.nominal, profile)
    return SpeedSchedule(
        "straight",
        np.array([0.0]),
        np.array([left]),
        np.array([right]),
        metres / speed,
        hold=True,
        description={"kind": "straight", "measured": True, "length": metres},
    )


class TapedRun:
    """A straight run the operator measures, paced by the operator; it quacks like a `SpeedSchedule`.

    The robot stands still until `go()` -- the operator has marked the floor under the axle
    midpoint -- then rests `REST` s, drives the run, rests `REST` s, and the phase ends. The phase
    lasts until then (`duration` is infinite before `go()`). `finish()` ends it: before `go()` the
    run is skipped, during it the robot slows to a stop where it is and rests (a shorter run,
    still from rest to rest). While it waits the engine does not stop the run for a marker the
    camera lost: the operator bends over the robot to mark the floor. Thread-safe: the app calls
    `go()` while the engine samples `at()`.
    """

    kind = "straight"
    hold = True
    closed_loop = False

    def __init__(
        self,
        profile: RobotProfile,
        metres: float,
        speed: float,
        *,
        backward: bool = False,
        period: float = 0.06,
    ) -> None:
        run = measured_run(profile, metres, speed, backward=backward)
        # The driver sends whole speed units and the engine changes the command once a period: planned
        # with what is sent, the run is `metres` long within half a period's travel. (Planned with
        # 9.55 units sent as 10, a 0.15 m run on the Khepera II was 5 mm long.)
        left, right = (math.copysign(max(1, round(abs(u))), u) for u in (run.left[0], run.right[0]))
        nominal, unit = profile.nominal, profile.speed_unit
        actual = 0.5 * unit * (nominal.r_left * abs(left) + nominal.r_right * abs(right))  # m/s
        drive = max(1, round(metres / (actual * period))) * period
        self.metres = metres
        self.description: dict[str, Any] = {
            **run.description,
            "speed": actual,
            "direction": "backward" if backward else "forward",
        }
        # The run between its rests, as the engine and the Path step predict and check it.
        self.planned = SpeedSchedule(
            "straight",
            np.array([0.0, REST, REST + drive]),
            np.array([0.0, left, 0.0]),
            np.array([0.0, right, 0.0]),
            2.0 * REST + drive,
            hold=True,
            description=self.description,
        )
        self._lock = threading.Lock()
        self.duration = math.inf
        self._go: float | None = None
        self._cut: float | None = None  # where finish() cut the run short
        self._entered = False  # the engine has begun this phase
        self._last_t = 0.0

    @property
    def peak_units(self) -> float:
        return self.planned.peak_units

    @property
    def waiting(self) -> bool:
        """The engine is in this phase and the robot stands still for the operator's go."""
        with self._lock:
            return self._entered and self._go is None and not math.isfinite(self.duration)

    @property
    def finished(self) -> bool:
        """Its end is known: the run was started (it ends after its rests), skipped or ended."""
        return math.isfinite(self.duration)

    def go(self) -> bool:
        """Start the run now; False (and nothing happens) unless the phase is waiting for it."""
        with self._lock:
            if not self._entered or self._go is not None or math.isfinite(self.duration):
                return False
            self._go = self._last_t
            self.duration = self._go + self.planned.duration
            return True

    def finish(self) -> None:
        """End the phase now: skipped before `go()`; during the run the wheels ramp down where the
        robot is and it rests before the next phase (a shorter run, still measurable)."""
        with self._lock:
            if self._go is None:
                self.duration = min(self.duration, self._last_t)
            elif self._cut is None:
                self._cut = self._last_t
                self.duration = min(self.duration, self._cut + 1.5 * REST)  # the ramp down, then rest

    def at(self, t: float) -> tuple[float, float]:
        with self._lock:
            self._entered = True
            self._last_t = max(self._last_t, t)
            if t >= self.duration or self._go is None or (self._cut is not None and t >= self._cut):
                return 0.0, 0.0
            return self.planned.at(t - self._go)
