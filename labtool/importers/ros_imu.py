"""The robot's gyro from a ROS bag: `sensor_msgs/Imu` as a heading reference without a camera.

An IMU message carries the angular velocity in the IMU's frame and, where its filter estimates
one, an orientation; `orientation_covariance[0] == -1` says it does not (REP 145). labtool takes
the rate about z (the floor's up: an IMU mounted level, z up, as REP 103 has it) and the
orientation's yaw where there is one. The yaw is kept in imu.csv; the estimate uses the rate
(docs/onboard.md). Decoded like every other stream (`ros_streams.Stream`): in bulk where the
messages share a layout, one by one otherwise; then checked as every importer's gyro is
(`labtool.importers.gyro`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from labtool.errors import BadInput
from labtool.importers.gyro import gyro_series
from labtool.importers.recording import ImuSeries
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


def onboard_imu(gyro: tuple[np.ndarray, np.ndarray], name: str) -> tuple[ImuSeries, dict[str, Any]]:
    """The gyro's z rate and, where the IMU gave one, the orientation's yaw (`gyro.gyro_series`:
    in time order, checked), with its notes."""
    t, values = gyro
    rate, qx, qy, qz, qw, cov0 = values.T
    norm = np.sqrt(qx**2 + qy**2 + qz**2 + qw**2)
    given = (cov0 != -1.0) & np.isfinite(norm) & (norm > 1e-9)
    with np.errstate(invalid="ignore", divide="ignore"):
        yaw = np.arctan2(2.0 * (qw * qz + qx * qy), qw**2 + qx**2 - qy**2 - qz**2)
    yaw = np.where(given, yaw, np.nan)
    series, notes = gyro_series(t, rate, yaw, name, "sensor_msgs/Imu is rad/s")
    kept = "the orientation's yaw" if series.yaw is not None else "none (orientation_covariance[0] is -1)"
    return series, {
        "topic": name,
        "type": IMU_TYPE,
        **notes,
        "yaw": kept,
        "axis": "angular_velocity.z (the IMU level, z up)",
    }
