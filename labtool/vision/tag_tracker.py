"""Printed-tag tracking: the robot's pose in the floor frame from an ArUco or AprilTag in each frame.

OpenCV finds the tag (`cv2.aruco.ArucoDetector`; the old `estimatePoseSingleMarkers` is gone
from 4.7 on, and its pose would be of a tag in space, not on the known plane anyway). Its four
corners, refined to subpixel, are mapped through labtool's floor model to the plane at the
marker's height, exactly as the LEDs are: the tag's centre is the mean of the four, its heading
the mean direction of its x edges (corner 0 -> 1, 3 -> 2) and of its y edges turned a right angle,
and its sides must measure the printed size, which rejects a tag of another size or at another
height. The pose is then the wheel-axle midpoint, offset from the tag's centre as the LED
marker's is.

Statuses are the LED tracker's: `missing` (the id was not seen), `rejected` (seen, but twice, of
the wrong size, or where the robot cannot be). Tags of other ids -- another robot's, one on the
floor -- are ignored. Locked on, only a window around the predicted position is searched (the
detector's cost grows with the pixels it thresholds), the whole frame when that fails.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from labtool.errors import BadInput
from labtool.kinematics.marker import MarkerMount, TagSpec
from labtool.vision.camera_model import CameraModel
from labtool.vision.tracker import MarkerGeometry, TrackResult, _axle_pose, _Lock, marker_plane, relock

REFINEMENTS = ("subpix", "contour", "apriltag", "none", "cornersubpix")


@dataclass(frozen=True)
class TagGeometry:
    """The tag on the robot as the tracker needs it (the tracker's view of a `MarkerMount` with a tag).

    `axle_offset` is the vector from the tag's centre to the wheel-axle midpoint in the vehicle
    frame; `heading_offset` the vehicle heading minus the tag's x axis; `height=None` takes the
    camera file's marker height. `size_tolerance` is the relative error allowed on a side.
    """

    tag: TagSpec
    height: float | None = None
    axle_offset: tuple[float, float] = (0.0, 0.0)
    heading_offset: float = 0.0
    size_tolerance: float = 0.12

    @classmethod
    def of(cls, mount: MarkerMount, height: float | None = None) -> TagGeometry:
        if mount.tag is None:
            raise BadInput("this marker is a pair of LEDs, not a tag")
        return cls(mount.tag, height, mount.axle_offset, mount.heading_offset)

    @property
    def mount(self) -> MarkerMount:
        ax, ay = self.axle_offset
        return MarkerMount(forward=-ax, left=-ay, yaw=-self.heading_offset, tag=self.tag)

    @property
    def separation(self) -> float:
        """The tag's back-to-front edge distance: its stored pixels are those two edges' midpoints."""
        return self.tag.size

    def pixel_pair(self) -> MarkerGeometry:
        """The geometry that re-maps the stored pixels (the midpoints of the back and front edges)."""
        return MarkerGeometry(
            separation=self.tag.size, height=self.height, axle_offset=self.axle_offset,
            heading_offset=self.heading_offset,
            separation_tolerance=self.size_tolerance * self.tag.size,
        )


@dataclass(frozen=True)
class TagTrackerConfig:
    refinement: str = "cornersubpix"  # REFINEMENTS; bench/vision.py measures them (docs/benchmarks.md)
    gate_radius: float = 0.02  # m around the predicted axle position, plus max_speed * dt
    max_speed: float = 0.5  # m/s the robot cannot exceed
    lost_after: float = 1.0  # s without an ok frame before the lock is dropped
    window_pad: int = 12  # pixels around the predicted tag, beyond its paper and the gate


def detector_for(dictionary: str, refinement: str = "subpix") -> cv2.aruco.ArucoDetector:
    """OpenCV's detector for one dictionary, with the corner refinement named."""
    if refinement not in REFINEMENTS:
        raise BadInput(f"unknown corner refinement {refinement!r}: choose one of {', '.join(REFINEMENTS)}")
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = {
        "subpix": cv2.aruco.CORNER_REFINE_SUBPIX,
        "contour": cv2.aruco.CORNER_REFINE_CONTOUR,
        "apriltag": cv2.aruco.CORNER_REFINE_APRILTAG,
        "none": cv2.aruco.CORNER_REFINE_NONE,
        "cornersubpix": cv2.aruco.CORNER_REFINE_NONE,
    }[refinement]
    params.cornerRefinementWinSize = 3
    params.cornerRefinementMinAccuracy = 0.01
    params.cornerRefinementMaxIterations = 50
    return cv2.aruco.ArucoDetector(d, params)


_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 0.01)


def corner_subpix(grey: np.ndarray, corners: np.ndarray, cells: int) -> np.ndarray:
    """The four corners refined by `cv2.cornerSubPix` in a window scaled to the tag's cells.

    The window must stay within the corner's own cell: one that reaches the next cell's edges is
    pulled by them (a fixed 7x7 window costs an AprilTag 36h11 of 4.4-pixel cells 0.5 mm and 0.6
    degrees of bias); a window of 0.4 cell a side of the corner is as good as the contour fit.
    """
    side = float(np.mean(np.hypot(*(corners - np.roll(corners, -1, axis=0)).T)))
    half = int(min(5, max(1, round(0.4 * side / cells))))
    refined = cv2.cornerSubPix(
        grey, corners.reshape(-1, 1, 2).astype(np.float32), (half, half), (-1, -1), _SUBPIX_CRITERIA
    )
    return refined.reshape(4, 2)


@dataclass
class TagTracker:
    """Feed frames in time order with `update(t, frame)`; one `TrackResult` per frame, as `Tracker`.

    The result's front and back pixels are where the midpoints of the tag's front and back edges
    (as the four corners place them on the plane) appear: the pair a replay re-maps through a new
    calibration (`TagGeometry.pixel_pair`).
    """

    camera: CameraModel
    geometry: TagGeometry
    config: TagTrackerConfig = field(default_factory=TagTrackerConfig)

    def __post_init__(self) -> None:
        self.height, self._px_per_m = marker_plane(self.camera, self.geometry.height)
        tag = self.geometry.tag
        self._detector = detector_for(tag.dictionary, self.config.refinement)
        self._lock: _Lock | None = None

    @property
    def locked(self) -> bool:
        return self._lock is not None

    def reset(self) -> None:
        self._lock = None

    def update(self, t: float, frame: np.ndarray) -> TrackResult:
        if frame.ndim == 3 and frame.shape[2] == 3:
            colour = True
        elif frame.ndim == 2:
            colour = False
        else:
            raise BadInput("the tag tracker needs grey or BGR frames.")
        lock = self._lock
        if lock is not None and t - lock.t > self.config.lost_after:
            lock = self._lock = None
        result: TrackResult | None = None
        h, w = frame.shape[:2]
        if lock is not None:
            window = self._window(t, lock, (h, w))
            if window is not None:
                result = self._search(t, frame, colour, window, lock)
                if not result.ok:
                    result = None  # look at the whole frame before giving up
        if result is None:
            result = self._search(t, frame, colour, (0, w, 0, h), lock)
        if result.ok:
            self._relock(result)
        return result

    # -- per frame ------------------------------------------------------------------------
    def _predict(self, t: float, lock: _Lock) -> tuple[float, float, float, float]:
        dt = max(0.0, t - lock.t)
        return lock.x + lock.vx * dt, lock.y + lock.vy * dt, lock.theta + lock.omega * dt, dt

    def _gate(self, dt: float) -> float:
        return self.config.gate_radius + self.config.max_speed * dt

    def _window(self, t: float, lock: _Lock, shape: tuple[int, int]) -> tuple[int, int, int, int] | None:
        x, y, th, dt = self._predict(t, lock)
        cx, cy = self._tag_centre(x, y, th)
        uv = self.camera.project_at_height(np.array([[cx, cy]]), self.height)[0]
        if not np.all(np.isfinite(uv)):
            return None
        # The tag's paper (a cell of margin each side) turned any way, and the gate around it.
        half = self.geometry.tag.size * (0.5 + 1.0 / self.geometry.tag.cells) * math.sqrt(2)
        reach = (half + self._gate(dt)) * self._px_per_m * 1.2 + self.config.window_pad
        h, w = shape
        u0, u1 = max(int(uv[0] - reach), 0), min(int(uv[0] + reach) + 1, w)
        v0, v1 = max(int(uv[1] - reach), 0), min(int(uv[1] + reach) + 1, h)
        if u1 - u0 < 16 or v1 - v0 < 16:
            return None
        return (u0, u1, v0, v1)

    def _search(
        self, t: float, frame: np.ndarray, colour: bool, box: tuple[int, int, int, int], lock: _Lock | None
    ) -> TrackResult:
        u0, u1, v0, v1 = box
        roi = frame[v0:v1, u0:u1]
        grey = cv2.cvtColor(roi, cv2.COLOR_BGR2GRAY) if colour else roi
        corners, ids, _ = self._detector.detectMarkers(grey)
        tag = self.geometry.tag
        found = []
        if ids is not None:
            for c, i in zip(corners, np.asarray(ids).ravel(), strict=True):
                if int(i) == tag.id:
                    found.append(np.asarray(c, dtype=np.float32).reshape(4, 2))
        if not found:
            return TrackResult(t, "missing", reason=f"{tag.describe()} not found")
        if len(found) > 1:
            reason = f"{tag.describe()} seen {len(found)} times: cannot tell which is the robot"
            return TrackResult(t, "rejected", reason=reason)
        px = found[0]
        if self.config.refinement == "cornersubpix":
            px = corner_subpix(grey, px, tag.cells)
        px = px.astype(np.float64) + np.array([u0, v0], dtype=np.float64)
        return self._pose(t, px, lock)

    def _pose(self, t: float, px: np.ndarray, lock: _Lock | None) -> TrackResult:
        tag = self.geometry.tag
        p = self.camera.pixels_to_plane(px, self.height)
        if not np.all(np.isfinite(p)):
            return TrackResult(t, "rejected", reason="the tag maps outside the floor plane")
        x_edges = (p[1] - p[0]) + (p[2] - p[3])
        y_edges = (p[0] - p[3]) + (p[1] - p[2])
        direction = x_edges + np.array([y_edges[1], -y_edges[0]])  # y turned -90 degrees is x
        heading = math.atan2(direction[1], direction[0])
        centre = p.mean(axis=0)
        sides = np.hypot(*(p - np.roll(p, -1, axis=0)).T)
        u = np.array([math.cos(heading), math.sin(heading)]) * tag.size / 2
        front, back = centre + u, centre - u
        fb = self.camera.project_at_height(np.stack([front, back]), self.height)
        x, y, th = _axle_pose(front, back, self.geometry)

        def result(status: str, reason: str = "") -> TrackResult:
            ok = status == "ok"
            return TrackResult(
                t, status,
                x=x if ok else math.nan, y=y if ok else math.nan, theta=th if ok else math.nan,
                u_front=float(fb[0, 0]), v_front=float(fb[0, 1]),
                u_back=float(fb[1, 0]), v_back=float(fb[1, 1]),
                reason=reason,
            )

        worst = float(np.max(np.abs(sides - tag.size)))
        if worst > self.geometry.size_tolerance * tag.size:
            return result(
                "rejected",
                f"tag sides {1000 * sides.min():.1f}-{1000 * sides.max():.1f} mm, printed "
                f"{1000 * tag.size:g} mm (another size, or another height than {1000 * self.height:g} mm?)",
            )
        if lock is not None:
            px_, py_, _, dt = self._predict(t, lock)
            jump = math.hypot(x - px_, y - py_)
            if jump > self._gate(dt):
                return result(
                    "rejected",
                    f"marker {1000 * jump:.0f} mm from where the robot can be (gate "
                    f"{1000 * self._gate(dt):.0f} mm)",
                )
        return result("ok")

    def _tag_centre(self, x: float, y: float, th: float) -> tuple[float, float]:
        c, s = math.cos(th), math.sin(th)
        ox, oy = self.geometry.axle_offset
        return x - (c * ox - s * oy), y - (s * ox + c * oy)

    def _relock(self, r: TrackResult) -> None:
        self._lock = relock(self._lock, r, self.config.max_speed)
