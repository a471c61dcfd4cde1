"""Pose references other than the overhead camera: a scan matcher's drifting pose, positions only.

`labtool simulate --reference` (docs/cli.md) makes sessions as robots without an overhead camera
record them, so the estimate, the screen and the demo are exercised on them:

- `lidar`: a scan matcher's (or visual odometry's) pose of the lidar, which sits off the axle, in
  the frame of its first scan. Each pose is the one before it composed with the matched relative
  motion, which carries white noise (`drift_xy` each way, `drift_theta`, per scan): the error is a
  random walk of the pose, not white noise about it.
- `positions`: a position of a point on the robot (a UWB tag, a total station's prism, one LED)
  with white noise and no heading at all.

The truth of the mount is recorded as `simulation.marker`, and the stream's kind as the manifest's
`pose_source` (docs/session-format.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from labtool.kinematics.marker import MarkerMount
from labtool.session.pose_source import PoseSource

# `--reference` choices; camera is the default; imu has no pose stream (the gyro and a tape:
# `simulation.core._Onboard`).
REFERENCES = ("camera", "lidar", "positions", "imu")
OTHER_POSES = ("lidar", "positions")  # the references whose pose stream is not the camera's
# What each reference's stream is, as the manifest's pose_source records it.
SOURCES = {
    "camera": PoseSource("camera"),
    "lidar": PoseSource("scan-matcher"),
    "positions": PoseSource("positioning", heading=False),
}
# The lidar: increments with 0.5 mm / 0.05 degree noise at 10 Hz, mounted off the axle
# (a TurtleBot3's LDS sits 32 mm behind it; a few millimetres sideways and a degree of yaw as built).
LIDAR_PERIOD = 0.1
LIDAR_DRIFT = (0.0005, math.radians(0.05))
LIDAR_MOUNT = MarkerMount(forward=-0.032, left=0.004, yaw=math.radians(1.0))
POSITIONS_PERIOD = 0.2  # 5 Hz
POSITIONS_NOISE = 0.002  # m
REFERENCE_PERIODS = {"camera": 0.050, "lidar": LIDAR_PERIOD, "positions": POSITIONS_PERIOD, "imu": 0.050}


# What a path identifies with each reference: `labtool plan --reference` says it under its table.
PLAN_NOTES = {
    "camera": "an overhead camera or motion capture: every path above identifies what its row says",
    "lidar": "a lidar's (or visual) odometry drifts, so only its relative motion counts: the radii and "
    "wheelbase need turning and driving as for a camera, and the sensor's mounting off the axle needs "
    "turning while driving (the generic path or figure8; a pure spin shows the offset but no radius); "
    "the CRLB above is the camera's, not the drifting source's",
    "positions": "positions without a heading (UWB, a total station): the paper's step 1 cannot run, and "
    "ml's heading comes only from the direction of travel, so the path must turn both ways (generic or "
    "figure8); a straight line or a circle one way identifies neither the wheelbase nor the radii apart; "
    "the CRLB above is that of positions only (x and y, each track's start heading a nuisance; with --slip, "
    "that of the model with slip, each pose's heading a nuisance), at "
    f"{1 / POSITIONS_PERIOD:.0f} Hz",
    "imu": "the robot's gyro and tape-measured straight runs (docs/onboard.md): the gyro's bias is told "
    "from the radii's ratios to the wheelbase only where the wheel speeds vary or the robot rests, so "
    "drive a path that turns both ways at changing speeds (generic), and start with a measured straight "
    "run; the CRLB above is the camera's",
}


def compose(a: tuple[float, float, float], b: tuple[float, float, float]) -> tuple[float, float, float]:
    """a (+) b: the pose b, given in the frame of a."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], a[2] + b[2]


def between(a: tuple[float, float, float], b: tuple[float, float, float]) -> tuple[float, float, float]:
    """a^-1 (+) b: the pose b seen from a (the relative motion from a to b)."""
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    return c * dx + s * dy, -s * dx + c * dy, b[2] - a[2]


@dataclass
class ScanMatcher:
    """The chained pose of a sensor `mount`ed on the robot, from its first scan on."""

    mount: MarkerMount
    drift_xy: float
    drift_theta: float
    rng: np.random.Generator
    _last: tuple[float, float, float] | None = None
    _pose: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def observe(self, axle: tuple[float, float, float]) -> tuple[float, float, float]:
        sensor = compose(axle, self.mount.offsets)
        if self._last is not None:
            dx, dy, dth = between(self._last, sensor)
            nx, ny, nt = self.rng.standard_normal(3)
            step = (dx + self.drift_xy * nx, dy + self.drift_xy * ny, dth + self.drift_theta * nt)
            self._pose = compose(self._pose, step)
        self._last = sensor
        return self._pose


@dataclass
class PositionTracker:
    """The position of a point `mount`ed on the robot, white noise, no heading."""

    mount: MarkerMount
    sigma: float
    rng: np.random.Generator

    def observe(self, axle: tuple[float, float, float]) -> tuple[float, float, None]:
        x, y, _ = compose(axle, (self.mount.forward, self.mount.left, 0.0))
        nx, ny = self.rng.standard_normal(2)
        return x + self.sigma * float(nx), y + self.sigma * float(ny), None


def reference_stream(
    config: object, rng: np.random.Generator, told: MarkerMount
) -> ScanMatcher | PositionTracker | None:
    """The stream of a `LabConfig`'s reference (None: the camera, which `simulation.core` samples)."""
    kind = getattr(config, "reference", "camera")
    mount = getattr(config, "marker", None) or told
    if kind == "lidar":
        drift_xy, drift_theta = getattr(config, "drift", LIDAR_DRIFT)
        return ScanMatcher(mount, drift_xy, drift_theta, rng)
    if kind == "positions":
        return PositionTracker(mount, float(getattr(config, "sigma_xy", POSITIONS_NOISE)), rng)
    return None
