"""Where the tracked marker sits on the robot: its LED separation, its offset from the axle, its yaw.

The camera sees the marker, the odometry describes the wheel-axle midpoint: a marker 5 mm off
the axle moves the estimated parameters by about 1 % (docs/estimation.md). The mount is given
the way one measures it on the robot -- the LED midpoint relative to the axle midpoint, forward
and to the left, and the marker's yaw (back-to-front LED direction minus the vehicle heading) --
and converted once, at the tracker, into what the tracker needs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from labtool.errors import BadInput

MAX_OFFSET = 0.5  # m: a marker further than this from the axle is a typing error, not a robot
MAX_YAW = math.pi


@dataclass(frozen=True)
class MarkerMount:
    """The two-LED marker on the robot (metres, radians)."""

    separation: float = 0.04
    forward: float = 0.0  # LED midpoint ahead of the axle midpoint
    left: float = 0.0  # LED midpoint to the left of the axle midpoint
    yaw: float = 0.0  # back-to-front LED direction minus the vehicle heading

    def __post_init__(self) -> None:
        values = (self.separation, self.forward, self.left, self.yaw)
        if not all(isinstance(v, int | float) and math.isfinite(v) for v in values):
            raise BadInput("the marker's separation, offsets and yaw must be finite numbers")
        if not 0.005 <= self.separation <= 0.5:
            raise BadInput(
                f"the LED separation {self.separation:g} m is not between 0.005 and 0.5 m: give it in metres"
            )
        if max(abs(self.forward), abs(self.left)) > MAX_OFFSET:
            raise BadInput(
                f"the marker offset must be within {MAX_OFFSET:g} m of the axle: give it in metres"
            )
        if abs(self.yaw) > MAX_YAW:
            raise BadInput("the marker yaw must be within 180 degrees")

    @property
    def axle_offset(self) -> tuple[float, float]:
        """The vector from the LED midpoint to the axle midpoint, in the vehicle frame (the tracker's)."""
        return (-self.forward, -self.left)

    @property
    def heading_offset(self) -> float:
        """The vehicle heading minus the back-to-front LED direction (the tracker's)."""
        return -self.yaw

    @property
    def offsets(self) -> tuple[float, float, float]:
        """(forward, left, yaw): the three a calibration can estimate."""
        return (self.forward, self.left, self.yaw)

    def as_dict(self) -> dict[str, float]:
        return {"separation": self.separation, "forward": self.forward, "left": self.left, "yaw": self.yaw}

    def record(self) -> dict[str, Any]:
        """As a session manifest records it (camera.marker): the mount, and the tracker's view of it
        (axle_offset, heading_offset), which `labtool replay --retrack` re-maps pixels with."""
        return {
            "separation": self.separation,
            "forward": self.forward,
            "left": self.left,
            "yaw": self.yaw,
            "axle_offset": list(self.axle_offset),
            "heading_offset": self.heading_offset,
        }

    def describe(self) -> str:
        """'forward 5.0 mm, left -2.0 mm, yaw 1.50 deg': how messages name it."""
        return (
            f"forward {self.forward * 1000:.1f} mm, left {self.left * 1000:.1f} mm, "
            f"yaw {math.degrees(self.yaw):.2f} deg"
        )

    @classmethod
    def from_record(cls, info: object) -> MarkerMount | None:
        """From a session manifest's camera.marker (docs/session-format.md); None if it has none.

        Newer sessions record forward, left and yaw; older ones only the tracker's axle_offset and
        heading_offset, which say the same. A record that cannot be read is None, as none.
        """
        if not isinstance(info, dict):
            return None
        try:
            separation = float(info.get("separation", 0.04))
            if "forward" in info or "left" in info or "yaw" in info:
                forward, left = float(info.get("forward", 0.0)), float(info.get("left", 0.0))
                yaw = float(info.get("yaw", 0.0))
            else:
                ax, ay = (float(v) for v in info.get("axle_offset", (0.0, 0.0)))
                forward, left, yaw = -ax, -ay, -float(info.get("heading_offset", 0.0))
            return cls(separation, forward, left, yaw)
        except (TypeError, ValueError, BadInput):
            return None

    @classmethod
    def from_dict(cls, data: object, *, where: str) -> MarkerMount:
        """From a profile's [marker] table: separation, forward, left in metres, yaw_deg in degrees."""
        if not isinstance(data, dict):
            raise BadInput(f"{where}: [marker] must be a table of separation, forward, left, yaw_deg")
        unknown = set(data) - {"separation", "forward", "left", "yaw_deg"}
        if unknown:
            raise BadInput(f"{where}: [marker] has unknown key(s) {', '.join(sorted(unknown))}")
        values: dict[str, Any] = {}
        for key in ("separation", "forward", "left", "yaw_deg"):
            if key in data:
                value = data[key]
                if isinstance(value, bool) or not isinstance(value, int | float):
                    raise BadInput(f"{where}: marker.{key} must be a number")
                values[key] = float(value)
        yaw = math.radians(values.pop("yaw_deg", 0.0))
        try:
            return cls(**values, yaw=yaw)
        except BadInput as exc:
            raise BadInput(f"{where}: {exc}") from None

    @classmethod
    def parse(cls, text: str) -> MarkerMount:
        """'SEP,FORWARD,LEFT[,YAW_DEG]' as the command line takes it (metres, degrees)."""
        parts = [p.strip() for p in text.split(",")]
        try:
            values = [float(p) for p in parts]
        except ValueError:
            values = []
        if len(values) not in (3, 4):
            raise BadInput(
                f"'{text}' is not SEP,FORWARD,LEFT[,YAW_DEG]: give the LED separation and the LED "
                "midpoint's offset from the axle midpoint in metres, and the marker yaw in degrees, "
                "e.g. 0.04,0.01,0,2"
            )
        yaw = math.radians(values[3]) if len(values) == 4 else 0.0
        return cls(values[0], values[1], values[2], yaw)
