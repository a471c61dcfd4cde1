"""What a session's wheel angles carry besides the truth, as its manifest says: rounding and a walk.

Every count in encoders.csv is a wheel angle rounded to a count. For an encoder read as it is,
that is one rounding, uniform over a count: variance 1/12 counts². An import that averages the
k wheels of a side (a skid-steer) stores their counts summed, at k x N counts per revolution, so
that the mean stays an integer; but then a stored count is the sum of k roundings of N-count
encoders, and its rounding variance is k/12 stored counts², not 1/12: the mean of k independent
roundings has variance 1/(12 k) of a wheel's count, which is k²/(12 k) of the stored one. An
import that integrated wheel speeds adds a second error: each step's increment is uncertain, and
the angle's error is a random walk whose per-step variance the import measured.

Both are in the manifest (`source.wheels`, docs/session-format.md):
`rounding_variance_counts2` {left, right} (written with the sums), else, for sessions imported
before it, worked out from `wheels_per_side`; and `integration.step_angle_variance_rad2` {left,
right}. (A session imported before the key whose counts were rounded from mean angles at 2^20
counts per revolution, not summed, is taken as summed too: a rounding of 6e-6 rad, negligible either
way.) A session without `source` (labtool's own runs) has one rounding and no walk. A value of the
wrong type is an error naming the key, found when the session is read.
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
    """Each side's reading error: an independent rounding per reading, and a walk per step."""

    rounding: Sides = ROUNDED_ONCE  # counts² of encoders.csv, per reading
    walk: Sides = NO_WALK  # rad² of wheel angle each step between readings adds (a random walk)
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
# a thousand counts' std, a step's angle uncertain by a radian.
MOST_ROUNDING = 1e6  # counts²
MOST_WALK = 1.0  # rad² a step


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
    walk = NO_WALK
    integration = wheels.get("integration")
    if isinstance(integration, dict) and "step_angle_variance_rad2" in integration:
        key = "source.wheels.integration.step_angle_variance_rad2"
        walk = _sides(integration["step_angle_variance_rad2"], key, where, MOST_WALK)
    return WheelNoise(rounding, walk, per_side)
