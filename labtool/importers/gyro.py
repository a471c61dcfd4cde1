"""The robot's gyro as every importer hands it on: yaw rates (and yaws) at stamps, checked once.

A ROS bag's `sensor_msgs/Imu` (ros_imu) and a CSV log's rate or yaw column (csv_import) end
the same way: samples in time order, a repeated stamp keeping its first sample with a finite rate
(a rate has one value at one time), rows without a finite rate left out and counted, a rate in
degrees per second refused before it reads as tens of turns a second, a lone sample faster than any
robot turns (`MAX_RATE`, the session reader's too: a glitch) dropped and counted, and the notes
the manifest keeps under `source.imu`. A recording whose only reference is the gyro has no pose stream at all
(`without_poses`); `recording.write_session` writes imu.csv either way (docs/onboard.md).

A log with a yaw and no rate (an IMU whose filter publishes its heading only) gives its rate
as the central difference of the unwrapped yaw (`rate_from_yaw`): the estimate integrates the
rate by the trapezoid rule (docs/session-format.md, imu.csv), which gives the yaw's own changes
back to within the curvature of a step.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from labtool.errors import BadInput
from labtool.importers.recording import NS, ImuSeries, PoseSeries, Recording, WheelSeries
from labtool.session.data import MAX_RATE


def gyro_series(
    t_ns: np.ndarray, rate: np.ndarray, yaw: np.ndarray | None, name: str, unit_hint: str
) -> tuple[ImuSeries, dict[str, Any]]:
    """The gyro's samples (rad/s; the yaw in rad, NaN where there is none) in time order, checked,
    and their notes. `unit_hint` ends the sentence that refuses degrees per second (what the
    source's unit is, or the option that gives it)."""
    # Time order, and at one stamp a finite rate before an empty one: the first valid sample is kept.
    order = np.lexsort((~np.isfinite(rate), t_ns))
    t_ns, rate = t_ns[order], rate[order]
    yaw = None if yaw is None else yaw[order]
    first = np.concatenate(([True], np.diff(t_ns) != 0)) if t_ns.size else np.zeros(0, dtype=bool)
    finite = first & np.isfinite(rate)
    if not finite.any():
        raise BadInput(f"{name}: no sample carries a finite yaw rate; is it the gyro?")
    high = float(np.percentile(np.abs(rate[finite]), 99))
    if high > MAX_RATE:
        raise BadInput(
            f"{name}: the yaw rate reaches {high:.0f} rad/s (99th percentile), more than a robot turns; "
            f"is it in degrees per second? {unit_hint}"
        )
    possible = finite & (np.abs(np.where(finite, rate, 0.0)) <= MAX_RATE)
    has_yaw = yaw is not None and bool(np.isfinite(yaw[possible]).any())
    series = ImuSeries(t_ns[possible], rate[possible], yaw[possible] if has_yaw and yaw is not None else None)
    notes: dict[str, Any] = {
        "samples": int(possible.sum()),
        "non_finite_dropped": int((first & ~np.isfinite(rate)).sum()),
        "duplicate_stamps_dropped": int((~first).sum()),
        "impossible_dropped": int((finite & ~possible).sum()),
    }
    if series.t_ns.size > 1:
        period = float(np.median(np.diff(series.t_ns))) / NS
        notes["rate_hz"] = round(1.0 / period, 3) if period > 0 else None
    return series, notes


def rate_from_yaw(t_ns: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """The yaw rate (rad/s) at each stamp of a yaw (rad, any branch; NaN where lost): the central
    difference of the unwrapped yaw, one-sided at the ends and beside a lost sample."""
    rate = np.full(yaw.shape, np.nan)
    ok = np.flatnonzero(np.isfinite(yaw))
    if ok.size < 2:
        return rate
    t = (t_ns[ok] - t_ns[ok[0]]) / NS
    rate[ok] = np.gradient(np.unwrap(yaw[ok]), t)
    return rate


def without_poses(
    wheels: WheelSeries, ticks: int, notes: dict[str, Any], wheel_source: str, imu: ImuSeries, imu_source: str
) -> Recording:
    """A recording of the wheels and the gyro, with no pose stream at all. The gyro is then the
    reference, so `imu_source` (its topic or file) names it where messages name the poses' source:
    "the gyro (/imu, ...)", never an empty pair of brackets."""
    empty = np.zeros(0)
    poses = PoseSeries(np.zeros(0, dtype=np.int64), empty, empty, empty, np.zeros(0, dtype="<U8"))
    return Recording(wheels, poses, ticks, wheel_source, imu_source, notes, imu)
