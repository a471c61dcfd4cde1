"""What a session's wheel angles carry besides the truth, as its manifest says: rounding and a walk.

Every count in encoders.csv is a wheel angle rounded to a count. For an encoder read as it is,
that is one rounding, uniform over a count: variance 1/12 counts². An import that averages the
k wheels of a side (a skid-steer) stores their counts summed, at k x N counts per revolution, so
that the mean stays an integer; but then a stored count is the sum of k roundings of N-count
encoders, and its rounding variance is k/12 stored counts², not 1/12: the mean of k independent
roundings has variance 1/(12 k) of a wheel's count, which is k²/(12 k) of the stored one (and
k²/(12 n) for a side of n wheels scaled to k = lcm(left, right), `summed_rounding`). An
import that integrated wheel speeds adds a second error: each step's increment is uncertain, and
the angle's error is a random walk whose variance per second the import measured.

Both are in the manifest (`source.wheels`, docs/session-format.md):
`rounding_variance_counts2` {left, right} (written with the sums), else, for sessions imported
before it, worked out from `wheels_per_side`; and `integration.walk_variance_rad2_per_s` {left,
right}, else, for sessions imported before it, `integration.step_angle_variance_rad2` per step
of `integration.step_s` (the median step of encoders.csv, as estimates then applied it; a wheel
published faster than the first left one was understated there, and needs importing again). (A
session imported before the rounding key whose counts were rounded from mean angles at 2^20 counts
per revolution, not summed, is taken as summed too: a rounding of 6e-6 rad, negligible either way.)
A session without `source` (labtool's own runs) has one rounding and no walk. A value of the wrong
type is an error naming the key, found when the session is read.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

from labtool.errors import SessionError

ONE_ROUNDING = 1.0 / 12.0  # counts²: a reading rounded to a count, its error uniform over one count


class Sides(NamedTuple):
    left: float
    right: float


ROUNDED_ONCE = Sides(ONE_ROUNDING, ONE_ROUNDING)
NO_WALK = Sides(0.0, 0.0)


@dataclass(frozen=True)
class WheelNoise:
    """Each side's reading error: an independent rounding per reading, and a walk in time."""

    rounding: Sides = ROUNDED_ONCE  # counts² of encoders.csv, per reading
    walk_rate: Sides = NO_WALK  # rad²/s of wheel angle: a step of dt between readings adds dt times it
    wheels_per_side: tuple[int, int] = (1, 1)  # the wheels each side's angle is the mean of

    @property
    def averaged(self) -> bool:
        return max(self.wheels_per_side) > 1


def summed_rounding(left: int, right: int) -> Sides:
    """The rounding variance (stored counts²) of each side's count when it is the sum of its wheels'
    counts scaled to lcm(left, right) wheels: k²/(12 n) for n wheels scaled to k, the mean of n
    independent roundings of a wheel's count (1/(12 n) wheel counts²) in counts k times finer."""
    k = math.lcm(left, right)
    return Sides(k * k * ONE_ROUNDING / left, k * k * ONE_ROUNDING / right)


# Beyond these no import writes a value, and past them the covariances it feeds overflow: a rounding of
# a thousand counts' std, an angle uncertain by a radian after a second (or, before the rate, a step).
MOST_ROUNDING = 1e6  # counts²
MOST_WALK = 1.0  # rad² a second (rad² a step for the old key)
RATE_KEY = "walk_variance_rad2_per_s"  # source.wheels.integration's walk, rad²/s
OLD_STEP_KEY = "step_angle_variance_rad2"  # before it: rad² per step (of the wheel's own topic)


def _sides(value: object, key: str, where: str, most: float) -> Sides:
    if not isinstance(value, dict) or not all(
        isinstance(value.get(s), int | float)
        and not isinstance(value.get(s), bool)
        and math.isfinite(value[s])
        and 0 <= value[s] <= most
        for s in ("left", "right")
    ):
        raise SessionError(
            f"{where}: {key} must be an object of two numbers from 0 to {most:g}, left and right; "
            "import the recording again"
        )
    return Sides(float(value["left"]), float(value["right"]))


def _per_side(value: object, where: str) -> tuple[int, int]:
    """`wheels_per_side` as [left, right] (or {left, right}, as CSV imports first wrote it)."""
    pair = [value.get("left"), value.get("right")] if isinstance(value, dict) else value
    if (
        not isinstance(pair, list | tuple)
        or len(pair) != 2
        or not all(isinstance(n, int) and not isinstance(n, bool) and n >= 1 for n in pair)
    ):
        raise SessionError(
            f"{where}: source.wheels.wheels_per_side must be [left, right], whole numbers >= 1"
        )
    return int(pair[0]), int(pair[1])


def wheel_noise(manifest: dict[str, Any], where: str = "session.json") -> WheelNoise:
    """What the manifest says of the readings' errors (the module notes say how)."""
    source = manifest.get("source")
    wheels = source.get("wheels") if isinstance(source, dict) else None
    if not isinstance(wheels, dict):
        return WheelNoise()
    per_side = (1, 1)
    if "wheels_per_side" in wheels:
        per_side = _per_side(wheels["wheels_per_side"], where)
    rounding = ROUNDED_ONCE
    if "rounding_variance_counts2" in wheels:
        key = "source.wheels.rounding_variance_counts2"
        rounding = _sides(wheels["rounding_variance_counts2"], key, where, MOST_ROUNDING)
    elif max(per_side) > 1:  # imported before the key: the counts of several wheels were summed
        rounding = summed_rounding(*per_side)
    integration = wheels.get("integration")
    return WheelNoise(rounding, _walk_rate(integration, where), per_side)


def _walk_rate(integration: object, where: str) -> Sides:
    """The walk per second: the key, or the old per-step key over the step it was applied per."""
    if not isinstance(integration, dict):
        return NO_WALK
    key = "source.wheels.integration."
    if RATE_KEY in integration:
        return _sides(integration[RATE_KEY], key + RATE_KEY, where, MOST_WALK)
    if OLD_STEP_KEY not in integration:
        return NO_WALK
    per_step = _sides(integration[OLD_STEP_KEY], key + OLD_STEP_KEY, where, MOST_WALK)
    step = integration.get("step_s")
    number = isinstance(step, int | float) and not isinstance(step, bool)
    if not (number and math.isfinite(step) and step > 0):
        raise SessionError(
            f"{where}: {key}step_s must be a positive number of seconds (the step "
            "step_angle_variance_rad2 is per); import the recording again"
        )
    return Sides(per_step.left / step, per_step.right / step)
