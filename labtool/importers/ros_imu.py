"""The robot's gyro from a ROS bag: `sensor_msgs/Imu` as a heading reference without a camera.

An IMU message carries the angular velocity in the IMU's frame and, where its filter estimates
one, an orientation; `orientation_covariance[0] == -1` says it does not (REP 145). labtool takes
the rate about z (the floor's up: an IMU mounted level, z up, as REP 103 has it) and the
orientation's yaw where there is one. The yaw is kept in imu.csv; the estimate uses the rate
(docs/onboard.md). Decoded like every other stream (`ros_streams.Stream`): in bulk where the
messages share a layout, one by one otherwise.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from labtool.errors import BadInput
from labtool.importers.recording import ImuSeries, PoseSeries, Recording, WheelSeries
from labtool.importers.ros_streams import Stream

IMU_TYPE = "sensor_msgs/msg/Imu"
_PATHS = [
    "angular_velocity.z",
    "orientation.x",
    "orientation.y",
    "orientation.z",
    "orientation.w",
    "orientation_covariance[0]",
]


class ImuStream(Stream):
    """The z rate (rad/s), the orientation quaternion and whether the orientation is given."""

    width = 6

    def fields(self, msg: Any, msgtype: str) -> list[str] | None:
        return self._stamped(list(_PATHS))

    def values(self, msg: Any, msgtype: str, receive_ns: int) -> tuple[int, list[float]] | None:
        q = msg.orientation
        row = [msg.angular_velocity.z, q.x, q.y, q.z, q.w, msg.orientation_covariance[0]]
        return self.stamp(msg, receive_ns), [float(v) for v in row]

    def result(self, typestore: Any, ros1: bool) -> tuple[np.ndarray, np.ndarray]:
        t, v = self.rows(typestore, ros1)
        if not t.size:
            raise BadInput(f"{self.name} holds no messages")
        return t, v


def imu_series(t: np.ndarray, values: np.ndarray, name: str) -> tuple[ImuSeries, dict[str, Any]]:
    """The yaw rate of each sample (non-finite ones left out) and the yaw where the IMU gave one."""
    rate, qx, qy, qz, qw, cov0 = values.T
    finite = np.isfinite(rate)
    if not finite.any():
        raise BadInput(f"{name}: no message carries a finite angular_velocity.z; is it the gyro's topic?")
    norm = np.sqrt(qx**2 + qy**2 + qz**2 + qw**2)
    given = (cov0 != -1.0) & np.isfinite(norm) & (norm > 1e-9)
    with np.errstate(invalid="ignore", divide="ignore"):
        yaw = np.arctan2(2.0 * (qw * qz + qx * qy), qw**2 + qx**2 - qy**2 - qz**2)
    yaw = np.where(given, yaw, np.nan)
    keep = finite
    has_yaw = bool(given[keep].any())
    series = ImuSeries(t[keep], rate[keep], yaw[keep] if has_yaw else None)
    notes = {
        "samples": int(keep.sum()),
        "non_finite_dropped": int((~finite).sum()),
        "yaw": "the orientation's yaw" if has_yaw else "none (orientation_covariance[0] is -1)",
        "axis": "angular_velocity.z (the IMU level, z up)",
    }
    if keep.sum() > 1:
        period = float(np.median(np.diff(t[keep]))) / 1e9
        notes["rate_hz"] = round(1.0 / period, 3) if period > 0 else None
    return series, notes


def check_rate_units(series: ImuSeries, name: str) -> None:
    """A yaw rate in degrees per second reads as a robot spinning tens of turns a second: refused."""
    if series.yaw_rate.size and float(np.percentile(np.abs(series.yaw_rate), 99)) > 4 * math.tau:
        raise BadInput(
            f"{name}: the yaw rate reaches {np.percentile(np.abs(series.yaw_rate), 99):.0f} rad/s (99th "
            "percentile), more than a robot turns; is it in degrees per second? sensor_msgs/Imu is rad/s"
        )


def without_poses(wheels: WheelSeries, ticks: int, notes: dict[str, Any]) -> Recording:
    """A recording of the wheels and (added by the caller) the gyro, with no pose stream at all."""
    empty = np.zeros(0)
    poses = PoseSeries(np.zeros(0, dtype=np.int64), empty, empty, empty, np.zeros(0, dtype="<U8"))
    source = notes.pop("wheel_source", "")
    return Recording(wheels, poses, ticks, source, "", notes)


def onboard_imu(gyro: tuple[np.ndarray, np.ndarray], name: str) -> tuple[ImuSeries, dict[str, Any]]:
    """The gyro's rows in time order (a repeated stamp keeps its first sample), checked, with its notes."""
    t, values = gyro
    order = np.argsort(t, kind="stable")
    t, values = t[order], values[order]
    keep = np.concatenate(([True], np.diff(t) != 0)) if t.size else np.zeros(0, dtype=bool)
    series, notes = imu_series(t[keep], values[keep], name)
    check_rate_units(series, name)
    return series, {"topic": name, "type": IMU_TYPE, **notes}
