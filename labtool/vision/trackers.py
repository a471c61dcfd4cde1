"""Which tracker follows a marker: the two-LED `Tracker` or the printed-tag `TagTracker`.

Both take frames in time order through `update(t, frame)` and return a `TrackResult`, so the
capture's pose feed, re-tracking and `labtool camera track` choose one here, from the marker as
mounted, and never ask which it is again.
"""

from __future__ import annotations

from typing import Any

from labtool.kinematics.marker import MarkerMount
from labtool.vision.camera_model import CameraModel
from labtool.vision.tag_tracker import TagGeometry, TagTracker
from labtool.vision.tracker import MarkerGeometry, Tracker

Geometry = MarkerGeometry | TagGeometry
MarkerTracker = Tracker | TagTracker


def geometry_of(mount: MarkerMount, height: float | None = None) -> Geometry:
    """The tracker's view of a marker as mounted on the robot (LEDs or a tag)."""
    return TagGeometry.of(mount, height) if mount.tag is not None else MarkerGeometry.of(mount, height)


def tracker_for(camera: CameraModel, geometry: Geometry) -> MarkerTracker:
    if isinstance(geometry, TagGeometry):
        return TagTracker(camera, geometry)
    return Tracker(camera, geometry)


def marker_record(geometry: Geometry, height: float | None) -> dict[str, Any]:
    """The marker as the session manifest records it (camera.marker), so a replay re-maps pixels the
    same way and the estimation knows which point the poses are of: the mount (forward, left, yaw),
    the tracker's axle_offset and heading_offset, the height, and the LED colours or the tag."""
    out: dict[str, Any] = {**geometry.mount.record(), "height": height}
    if isinstance(geometry, MarkerGeometry):
        out.update({"front": geometry.front.name, "back": geometry.back.name})
    return out
