"""Where the tracked marker sits on the robot: two LEDs or a printed tag, its offset from the axle, its yaw.

The camera sees the marker, the odometry describes the wheel-axle midpoint: a marker 5 mm off
the axle moves the estimated parameters by about 1 % (docs/estimation.md). The mount is given
the way one measures it on the robot -- the LED midpoint relative to the axle midpoint, forward
and to the left, and the marker's yaw (back-to-front LED direction minus the vehicle heading) --
and converted once, at the tracker, into what the tracker needs.

A printed fiducial tag (ArUco, AprilTag) is a marker too: its centre and its x axis (OpenCV's
corner 0 to corner 1) play the LED midpoint and the back-to-front direction, so the same offset
and yaw say where it sits, and the estimation fits them the same way. `TagSpec` names the tag
without importing OpenCV: the table below is OpenCV's predefined dictionaries (a test checks it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from labtool.errors import BadInput

# OpenCV's predefined dictionaries (cv2.aruco.DICT_*): name -> (cells a side inside the border, ids).
TAG_DICTIONARIES: dict[str, tuple[int, int]] = {
    **{f"DICT_{n}X{n}_{k}": (n, k) for n in (4, 5, 6, 7) for k in (50, 100, 250, 1000)},
    "DICT_ARUCO_ORIGINAL": (5, 1024),
    "DICT_APRILTAG_16h5": (4, 30),
    "DICT_APRILTAG_25h9": (5, 35),
    "DICT_APRILTAG_36h10": (6, 2320),
    "DICT_APRILTAG_36h11": (6, 587),
    "DICT_ARUCO_MIP_36h12": (6, 250),
}
_DICTIONARY_KEYS = {name.upper(): name for name in TAG_DICTIONARIES}
MIN_TAG_SIZE, MAX_TAG_SIZE = 0.005, 0.5  # m: the black square's side
MAX_OFFSET = 0.5  # m: a marker further than this from the axle is a typing error, not a robot
MAX_YAW = math.pi


@dataclass(frozen=True)
class TagSpec:
    """A printed tag: its dictionary (OpenCV's name), its id in it, and the black square's side in metres."""

    dictionary: str
    id: int
    size: float

    def __post_init__(self) -> None:
        name = _DICTIONARY_KEYS.get(str(self.dictionary).upper())
        if name is None:
            raise BadInput(
                f"unknown tag dictionary {self.dictionary!r}: choose one of OpenCV's, e.g. DICT_4X4_50, "
                "DICT_5X5_100, DICT_APRILTAG_36h11 (docs/camera.md)"
            )
        object.__setattr__(self, "dictionary", name)
        count = TAG_DICTIONARIES[name][1]
        if isinstance(self.id, bool) or not isinstance(self.id, int) or not 0 <= self.id < count:
            raise BadInput(f"tag id {self.id!r}: {name} has ids 0 to {count - 1}")
        if not isinstance(self.size, int | float) or not math.isfinite(self.size) or not (
            MIN_TAG_SIZE <= self.size <= MAX_TAG_SIZE
        ):
            raise BadInput(
                f"the tag size {self.size!r} m is not between {MIN_TAG_SIZE:g} and {MAX_TAG_SIZE:g} m: give "
                "the black square's side in metres, e.g. 0.05"
            )

    @property
    def cells(self) -> int:
        """Cells a side of the black square, its one-cell black border included."""
        return TAG_DICTIONARIES[self.dictionary][0] + 2

    @property
    def text(self) -> str:
        """'DICT_4X4_50:7:0.05', as `--tag` takes it."""
        return f"{self.dictionary}:{self.id}:{self.size:g}"

    def describe(self) -> str:
        return f"tag {self.id} of {self.dictionary}, {self.size * 1000:g} mm"

    @classmethod
    def parse(cls, text: str) -> TagSpec:
        """'DICT:ID:SIZE' (the size in metres), as the command line and the app take it."""
        parts = [p.strip() for p in str(text).split(":")]
        try:
            if len(parts) != 3:
                raise ValueError
            tag_id, size = int(parts[1]), float(parts[2])
        except ValueError:
            raise BadInput(
                f"'{text}' is not DICT:ID:SIZE: give OpenCV's dictionary name, the tag's id and the side "
                "of its black square in metres, e.g. DICT_4X4_50:7:0.05"
            ) from None
        return cls(parts[0], tag_id, size)

    @classmethod
    def from_record(cls, info: object) -> TagSpec | None:
        """From camera.marker.tag of a session manifest or a profile's marker.tag: the `text` form."""
        if not isinstance(info, str):
            return None
        try:
            return cls.parse(info)
        except BadInput:
            return None


@dataclass(frozen=True)
class MarkerMount:
    """The marker on the robot (metres, radians): two LEDs `separation` apart, or a printed `tag`.

    For a tag, forward and left place its centre and yaw is its x axis minus the vehicle heading;
    `separation` is then not used.
    """

    separation: float = 0.04
    forward: float = 0.0  # LED midpoint (tag centre) ahead of the axle midpoint
    left: float = 0.0  # LED midpoint (tag centre) to the left of the axle midpoint
    yaw: float = 0.0  # back-to-front LED direction (tag x axis) minus the vehicle heading
    tag: TagSpec | None = None

    def __post_init__(self) -> None:
        values = {
            "LED separation": self.separation, "forward offset": self.forward,
            "left offset": self.left, "yaw": self.yaw,
        }  # fmt: skip
        bad = [name for name, v in values.items() if not (isinstance(v, int | float) and math.isfinite(v))]
        if bad:  # named, so that a message of an option that takes no separation does not speak of one
            numbers = "a finite number" if len(bad) == 1 else "finite numbers"
            raise BadInput(f"the marker's {' and '.join(bad)} must be {numbers}")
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

    def as_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "separation": self.separation, "forward": self.forward, "left": self.left, "yaw": self.yaw
        }
        if self.tag is not None:
            out["tag"] = self.tag.text
        return out

    def record(self) -> dict[str, Any]:
        """As a session manifest records it (camera.marker): the mount, and the tracker's view of it
        (axle_offset, heading_offset), which `labtool replay --retrack` re-maps pixels with; a tag's
        `tag` ('DICT:ID:SIZE') and its `size`."""
        out: dict[str, Any] = {
            "separation": self.separation,
            "forward": self.forward,
            "left": self.left,
            "yaw": self.yaw,
            "axle_offset": list(self.axle_offset),
            "heading_offset": self.heading_offset,
        }
        if self.tag is not None:
            del out["separation"]
            out.update({"kind": "tag", "tag": self.tag.text, "size": self.tag.size})
        return out

    def describe(self) -> str:
        """'forward 5.0 mm, left -2.0 mm, yaw 1.50 deg': how messages name it."""
        return (
            f"forward {self.forward * 1000:.1f} mm, left {self.left * 1000:.1f} mm, "
            f"yaw {math.degrees(self.yaw):.2f} deg"
        )

    def with_tag(self, tag: TagSpec | None) -> MarkerMount:
        """The same offsets and yaw, for a tag (None: for the LEDs)."""
        return MarkerMount(self.separation, self.forward, self.left, self.yaw, tag)

    @classmethod
    def from_record(cls, info: object) -> MarkerMount | None:
        """From a session manifest's camera.marker (docs/session-format.md); None if it has none.

        Newer sessions record forward, left and yaw; older ones only the tracker's axle_offset and
        heading_offset, which say the same. A record that cannot be read is None, as none.
        """
        if not isinstance(info, dict):
            return None
        tag = TagSpec.from_record(info.get("tag"))
        if info.get("kind") == "tag" and tag is None:
            return None
        try:
            separation = float(info.get("separation", 0.04))
            if "forward" in info or "left" in info or "yaw" in info:
                forward, left = float(info.get("forward", 0.0)), float(info.get("left", 0.0))
                yaw = float(info.get("yaw", 0.0))
            else:
                ax, ay = (float(v) for v in info.get("axle_offset", (0.0, 0.0)))
                forward, left, yaw = -ax, -ay, -float(info.get("heading_offset", 0.0))
            return cls(separation, forward, left, yaw, tag)
        except (TypeError, ValueError, BadInput):
            return None

    @classmethod
    def from_dict(cls, data: object, *, where: str) -> MarkerMount:
        """From a profile's [marker] table: separation, forward, left in metres, yaw_deg in degrees, and
        `tag = "DICT:ID:SIZE"` for a printed tag."""
        if not isinstance(data, dict):
            raise BadInput(f"{where}: [marker] must be a table of separation, forward, left, yaw_deg, tag")
        unknown = set(data) - {"separation", "forward", "left", "yaw_deg", "tag"}
        if unknown:
            raise BadInput(f"{where}: [marker] has unknown key(s) {', '.join(sorted(unknown))}")
        values: dict[str, Any] = {}
        tag = None
        if "tag" in data:
            if not isinstance(data["tag"], str):
                raise BadInput(f'{where}: marker.tag must be a string "DICT:ID:SIZE"')
            try:
                tag = TagSpec.parse(data["tag"])
            except BadInput as exc:
                raise BadInput(f"{where}: marker.tag: {exc}") from None
        for key in ("separation", "forward", "left", "yaw_deg"):
            if key in data:
                value = data[key]
                if isinstance(value, bool) or not isinstance(value, int | float):
                    raise BadInput(f"{where}: marker.{key} must be a number")
                values[key] = float(value)
        yaw = math.radians(values.pop("yaw_deg", 0.0))
        try:
            return cls(**values, yaw=yaw, tag=tag)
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

    @classmethod
    def parse_tag(cls, text: str) -> MarkerMount:
        """'DICT:ID:SIZE[,FORWARD,LEFT[,YAW_DEG]]' as `--tag` takes it: the tag, and its centre's offset
        from the axle midpoint (metres) and its x axis's yaw (degrees); no offset is 0, 0, 0."""
        spec, _, rest = str(text).partition(",")
        tag = TagSpec.parse(spec)
        if not rest.strip():
            return cls(tag=tag)
        pose = _pose_values(rest)
        if pose is None:
            raise BadInput(
                f"'{text}' is not DICT:ID:SIZE[,FORWARD,LEFT[,YAW_DEG]]: after the tag give its centre's "
                "offset from the axle midpoint in metres and its yaw in degrees, e.g. "
                "DICT_4X4_50:7:0.05,0.01,0,2"
            )
        return cls(forward=pose[0], left=pose[1], yaw=pose[2], tag=tag)

    @classmethod
    def parse_pose(cls, text: str) -> MarkerMount:
        """'FORWARD,LEFT[,YAW_DEG]': the marker's pose on the robot alone (metres, degrees), as `--tag`
        takes it after the tag; for a command that needs where the marker sits but not what it is."""
        pose = _pose_values(text)
        if pose is None:
            raise BadInput(
                f"'{text}' is not FORWARD,LEFT[,YAW_DEG]: give the marker's offset from the axle midpoint "
                "in metres and its yaw in degrees, e.g. 0.01,-0.005,2"
            )
        return cls(forward=pose[0], left=pose[1], yaw=pose[2])


def _pose_values(text: str) -> tuple[float, float, float] | None:
    """FORWARD,LEFT[,YAW_DEG] as (forward, left, yaw in radians), or None when it is not that."""
    try:
        values = [float(p.strip()) for p in str(text).split(",")]
    except ValueError:
        return None
    if len(values) not in (2, 3):
        return None
    return values[0], values[1], math.radians(values[2]) if len(values) == 3 else 0.0
