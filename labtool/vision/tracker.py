"""Two-LED marker tracking: the robot's pose in the floor frame from each camera frame.

Each LED is thresholded in HSV, then located by an intensity-weighted centroid
of a colour-difference image (a binary-mask centroid is ten times noisier,
docs/background/vision.md). Front and back LEDs are paired by their separation measured
in millimetres *on the plane at the marker's height*, which rejects
reflections and other robots; the pose is then the wheel-axle midpoint, offset
from the LED midpoint by a calibrated vector.

Every frame gets a status: `ok`, `missing` (an LED was not seen) or
`rejected` (LEDs were seen but failed the separation or gating checks). The
tracker never carries the last pose forward. Once locked on, it searches only
a window around the predicted position, which keeps a 1024x768 frame well
under a millisecond, and gates out jumps the robot cannot make.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import cv2
import numpy as np

from labtool.errors import BadInput
from labtool.kinematics.marker import MarkerMount
from labtool.vision.camera_model import CameraModel

STATUSES = ("ok", "missing", "rejected")


@dataclass(frozen=True)
class LedColour:
    """How one LED looks: OpenCV hue ranges (0-180, red wraps around 0) and the channel it lights.

    The centroid is weighted by `channel` minus the larger of the other two
    (BGR order: 0 blue, 1 green, 2 red), which is near zero on grey floors.
    """

    name: str
    hue_ranges: tuple[tuple[int, int], ...]
    channel: int
    s_min: int = 80
    v_min: int = 80

    @classmethod
    def named(cls, name: str) -> LedColour:
        try:
            return _NAMED[name.lower()]
        except KeyError:
            raise BadInput(
                f"unknown LED colour {name!r}: choose one of {', '.join(sorted(_NAMED))}."
            ) from None


RED = LedColour("red", ((0, 10), (170, 180)), channel=2)
GREEN = LedColour("green", ((40, 85),), channel=1)
BLUE = LedColour("blue", ((95, 130),), channel=0)
_NAMED = {c.name: c for c in (RED, GREEN, BLUE)}


@dataclass(frozen=True)
class MarkerGeometry:
    """The marker on the robot, metres.

    `axle_offset` is the vector from the LED midpoint to the wheel-axle
    midpoint in the vehicle frame (forward, left); `heading_offset` is the
    vehicle heading minus the back-to-front LED direction. `height=None` takes
    the camera file's marker height.
    """

    separation: float
    height: float | None = None
    axle_offset: tuple[float, float] = (0.0, 0.0)
    heading_offset: float = 0.0
    separation_tolerance: float = 0.006
    front: LedColour = RED
    back: LedColour = GREEN

    @classmethod
    def of(cls, mount: MarkerMount, height: float | None = None) -> MarkerGeometry:
        """The tracker's view of a marker mounted as measured on the robot (a profile's, `--marker`)."""
        return cls(
            separation=mount.separation,
            height=height,
            axle_offset=mount.axle_offset,
            heading_offset=mount.heading_offset,
        )

    @property
    def mount(self) -> MarkerMount:
        """The mount as measured on the robot (the inverse of `of`)."""
        ax, ay = self.axle_offset
        return MarkerMount(self.separation, -ax, -ay, -self.heading_offset)


@dataclass(frozen=True)
class TrackerConfig:
    min_area: int = 3  # pixels, after opening
    max_area: int = 2000
    max_candidates: int = 6  # per colour, largest first
    open_kernel: int = 3  # odd: an even kernel shifts blobs by a pixel
    centroid_pad: int = 3  # pixels around a blob's box for the weighted centroid
    gate_radius: float = 0.02  # m around the predicted axle position, plus max_speed * dt
    max_speed: float = 0.5  # m/s the robot cannot exceed
    lost_after: float = 1.0  # s without an ok frame before the lock is dropped


@dataclass
class TrackResult:
    """One frame: the pose (floor frame, theta wrapped to (-pi, pi]) and the LED pixels."""

    t: float
    status: str
    x: float = math.nan
    y: float = math.nan
    theta: float = math.nan
    u_front: float = math.nan
    v_front: float = math.nan
    u_back: float = math.nan
    v_back: float = math.nan
    reason: str = ""

    @property
    def ok(self) -> bool:
        return self.status == "ok"


@dataclass
class _Blob:
    u: float
    v: float
    area: int


# (separation error, separation, front index, back index, x, y, theta)
_Pair = tuple[float, float, int, int, float, float, float]


@dataclass
class _Lock:
    t: float
    x: float
    y: float
    theta: float
    vx: float = 0.0
    vy: float = 0.0
    omega: float = 0.0


def marker_plane(camera: CameraModel, height: float | None) -> tuple[float, float]:
    """The height of the plane a marker is tracked on (`height`, else the camera file's), and the
    pixels a metre spans there: what every tracker (LEDs, tags) needs of its calibration first."""
    if not camera.has_floor:
        raise BadInput("the camera has no floor calibration: run 'labtool camera floor' first.")
    height = height if height is not None else camera.marker_height
    if height is None:
        raise BadInput(
            "the marker height is unknown: give --marker-height, or 'labtool camera floor --marker-height'."
        )
    return float(height), float(camera.K[0, 0]) / max(camera.camera_centre()[2] - float(height), 1e-3)


@dataclass
class Tracker:
    """Feed frames in time order with `update(t, frame)`; one `TrackResult` per frame."""

    camera: CameraModel
    geometry: MarkerGeometry
    config: TrackerConfig = field(default_factory=TrackerConfig)

    def __post_init__(self) -> None:
        self.height, self._px_per_m = marker_plane(self.camera, self.geometry.height)
        if self.geometry.separation <= 0:
            raise BadInput("the LED separation must be positive.")
        if self.config.open_kernel % 2 == 0:
            raise BadInput("the opening kernel must have an odd size.")
        k = self.config.open_kernel
        self._kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (k, k))
        self._lock: _Lock | None = None

    @property
    def locked(self) -> bool:
        return self._lock is not None

    def reset(self) -> None:
        self._lock = None

    # -- per frame ------------------------------------------------------------------------
    def update(self, t: float, frame: np.ndarray) -> TrackResult:
        if frame.ndim != 3 or frame.shape[2] != 3:
            raise BadInput("the tracker needs colour (BGR) frames.")
        lock = self._lock
        if lock is not None and t - lock.t > self.config.lost_after:
            lock = self._lock = None
        result: TrackResult | None = None
        if lock is not None:
            window = self._window(t, lock, frame.shape)
            if window is not None:
                result = self._search(t, frame, window, lock)
                if not result.ok:
                    result = None  # look at the whole frame before giving up
        if result is None:
            result = self._search(t, frame, (0, frame.shape[1], 0, frame.shape[0]), lock)
        if result.ok:
            self._relock(result)
        return result

    def _window(
        self, t: float, lock: _Lock, shape: tuple[int, ...]
    ) -> tuple[int, int, int, int] | None:
        dt = max(0.0, t - lock.t)
        x, y = lock.x + lock.vx * dt, lock.y + lock.vy * dt
        th = lock.theta + lock.omega * dt
        front, back = self._led_positions(x, y, th)
        uv = self.camera.project_at_height(np.stack([front, back]), self.height)
        if not np.all(np.isfinite(uv)):
            return None
        reach = (self._gate(dt) + self.geometry.separation) * self._px_per_m * 1.3
        pad = reach + 2 * self.config.centroid_pad + 4
        h, w = shape[:2]
        u0 = max(int(uv[:, 0].min() - pad), 0)
        u1 = min(int(uv[:, 0].max() + pad) + 1, w)
        v0 = max(int(uv[:, 1].min() - pad), 0)
        v1 = min(int(uv[:, 1].max() + pad) + 1, h)
        if u0 >= u1 or v0 >= v1:
            return None
        return (u0, u1, v0, v1)

    def _gate(self, dt: float) -> float:
        return self.config.gate_radius + self.config.max_speed * dt

    def _search(
        self,
        t: float,
        frame: np.ndarray,
        box: tuple[int, int, int, int],
        lock: _Lock | None,
    ) -> TrackResult:
        u0, u1, v0, v1 = box
        roi = frame[v0:v1, u0:u1]
        hsv = cv2.cvtColor(roi, cv2.COLOR_BGR2HSV)
        fronts, front_cut = self._blobs(roi, hsv, self.geometry.front, u0, v0)
        backs, back_cut = self._blobs(roi, hsv, self.geometry.back, u0, v0)
        if not fronts or not backs:
            reason = self._missing_reason(fronts, backs, front_cut, back_cut)
            res = TrackResult(t, "missing", reason=reason)
            for blobs, side in ((fronts, "front"), (backs, "back")):
                if blobs:
                    setattr(res, f"u_{side}", blobs[0].u)
                    setattr(res, f"v_{side}", blobs[0].v)
            return res
        return self._pair(t, fronts, backs, lock)

    def _missing_reason(
        self, fronts: list[_Blob], backs: list[_Blob], front_cut: bool, back_cut: bool
    ) -> str:
        parts = []
        for blobs, cut, side, colour in (
            (fronts, front_cut, "front", self.geometry.front),
            (backs, back_cut, "back", self.geometry.back),
        ):
            if not blobs:
                where = "at the edge of the image" if cut else "not found"
                parts.append(f"{side} ({colour.name}) LED {where}")
        return " and ".join(parts)

    def _blobs(
        self, roi: np.ndarray, hsv: np.ndarray, colour: LedColour, u0: int, v0: int
    ) -> tuple[list[_Blob], bool]:
        """Candidate LEDs of one colour, largest first, and whether any was cut by the region's edge.

        A blob whose centroid window does not fit in the searched region is
        dropped: cut by the image border, its centroid would be biased inwards.
        """
        mask = None
        for lo, hi in colour.hue_ranges:
            m = cv2.inRange(hsv, (lo, colour.s_min, colour.v_min), (hi, 255, 255))
            mask = m if mask is None else cv2.bitwise_or(mask, m)
        assert mask is not None
        opened = cv2.morphologyEx(mask, cv2.MORPH_OPEN, self._kernel)
        # A distant LED can be smaller than the kernel: then keep the raw mask.
        n, _, stats, _ = cv2.connectedComponentsWithStats(opened, connectivity=8)
        if n <= 1 and cv2.countNonZero(mask) > 0:
            n, _, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        cfg = self.config
        pad = cfg.centroid_pad
        hh, ww = roi.shape[:2]
        order = sorted(range(1, n), key=lambda i: -stats[i, cv2.CC_STAT_AREA])
        blobs = []
        cut = False
        for i in order:
            area = int(stats[i, cv2.CC_STAT_AREA])
            if area < cfg.min_area or area > cfg.max_area:
                continue
            x, y, w, h = (int(stats[i, k]) for k in (0, 1, 2, 3))
            if x < pad or y < pad or x + w + pad > ww or y + h + pad > hh:
                cut = True
                continue
            centre = self._weighted_centroid(roi, colour.channel, x, y, w, h)
            if centre is not None:
                blobs.append(_Blob(centre[0] + u0, centre[1] + v0, area))
            if len(blobs) >= cfg.max_candidates:
                break
        return blobs, cut

    def _weighted_centroid(
        self, roi: np.ndarray, channel: int, x: int, y: int, w: int, h: int
    ) -> tuple[float, float] | None:
        """Centroid of (channel - max(other channels)) above the window's own background."""
        pad = self.config.centroid_pad
        x0, y0, x1, y1 = x - pad, y - pad, x + w + pad, y + h + pad
        win = roi[y0:y1, x0:x1].astype(np.int16)
        others = [c for c in range(3) if c != channel]
        diff = win[..., channel] - np.maximum(win[..., others[0]], win[..., others[1]])
        border = np.concatenate([diff[0], diff[-1], diff[1:-1, 0], diff[1:-1, -1]])
        background = float(np.median(border))
        peak = float(diff.max())
        if peak <= background:
            return None
        weights = diff.astype(np.float64) - (background + 0.1 * (peak - background))
        np.clip(weights, 0.0, None, out=weights)
        total = weights.sum()
        if total <= 0:
            return None
        vs, us = np.mgrid[y0:y1, x0:x1]
        return float((weights * us).sum() / total), float((weights * vs).sum() / total)

    def _pair(
        self, t: float, fronts: list[_Blob], backs: list[_Blob], lock: _Lock | None
    ) -> TrackResult:
        g = self.geometry
        f_xy = self.camera.pixels_to_plane(np.array([[b.u, b.v] for b in fronts]), self.height)
        b_xy = self.camera.pixels_to_plane(np.array([[b.u, b.v] for b in backs]), self.height)
        pairs: list[_Pair] = []
        for i in range(len(fronts)):
            for j in range(len(backs)):
                sep = float(np.hypot(*(f_xy[i] - b_xy[j])))
                if not math.isfinite(sep):
                    continue
                x, y, th = self._axle_pose(f_xy[i], b_xy[j])
                pairs.append((abs(sep - g.separation), sep, i, j, x, y, th))
        if not pairs:
            return TrackResult(t, "rejected", reason="LEDs map outside the floor plane")
        pairs.sort(key=lambda p: p[0])
        good = [p for p in pairs if p[0] <= g.separation_tolerance]

        def result(p: _Pair, status: str, reason: str) -> TrackResult:
            _, _, i, j, x, y, th = p
            ok = status == "ok"
            return TrackResult(
                t, status,
                x=x if ok else math.nan, y=y if ok else math.nan, theta=th if ok else math.nan,
                u_front=fronts[i].u, v_front=fronts[i].v, u_back=backs[j].u, v_back=backs[j].v,
                reason=reason,
            )

        if not good:
            best = pairs[0]
            return result(
                best, "rejected",
                f"LED separation {1000 * best[1]:.1f} mm, expected {1000 * g.separation:.1f} ± "
                f"{1000 * g.separation_tolerance:.1f} mm (a reflection or another robot?)",
            )
        if lock is not None:
            dt = max(0.0, t - lock.t)
            px, py = lock.x + lock.vx * dt, lock.y + lock.vy * dt
            good.sort(key=lambda p: math.hypot(p[4] - px, p[5] - py))
            best = good[0]
            jump = math.hypot(best[4] - px, best[5] - py)
            if jump > self._gate(dt):
                return result(
                    best, "rejected",
                    f"marker {1000 * jump:.0f} mm from where the robot can be (gate "
                    f"{1000 * self._gate(dt):.0f} mm)",
                )
            return result(best, "ok", "")
        best = good[0]
        rivals = [p for p in good[1:] if math.hypot(p[4] - best[4], p[5] - best[5]) > g.separation]
        if rivals:
            return result(
                best, "rejected", f"{len(rivals) + 1} markers in view: cannot tell which is the robot"
            )
        return result(best, "ok", "")

    def _axle_pose(self, front: np.ndarray, back: np.ndarray) -> tuple[float, float, float]:
        return _axle_pose(front, back, self.geometry)

    def _led_positions(self, x: float, y: float, th: float) -> tuple[np.ndarray, np.ndarray]:
        g = self.geometry
        led_heading = th - g.heading_offset
        c, s = math.cos(th), math.sin(th)
        ox, oy = g.axle_offset
        mid = np.array([x - (c * ox - s * oy), y - (s * ox + c * oy)])
        half = g.separation / 2 * np.array([math.cos(led_heading), math.sin(led_heading)])
        return mid + half, mid - half

    def _relock(self, r: TrackResult) -> None:
        self._lock = relock(self._lock, r, self.config.max_speed)


def relock(prev: _Lock | None, r: TrackResult, max_speed: float) -> _Lock:
    """The lock after an ok frame: its pose, and the velocities the window and gate predict with."""
    new = _Lock(r.t, r.x, r.y, r.theta)
    if prev is not None and r.t > prev.t:
        dt = r.t - prev.t
        new.vx, new.vy = (r.x - prev.x) / dt, (r.y - prev.y) / dt
        speed = math.hypot(new.vx, new.vy)
        if speed > max_speed:
            new.vx *= max_speed / speed
            new.vy *= max_speed / speed
        new.omega = float(_wrap(r.theta - prev.theta)) / dt
    return new


def _wrap(a: float | np.ndarray) -> float | np.ndarray:
    """Wrap angles to (-pi, pi], the branch a tracker reports."""
    w = math.pi - np.mod(math.pi - np.asarray(a, dtype=np.float64), 2 * math.pi)
    return float(w) if np.ndim(w) == 0 else w


class MountOffsets(Protocol):
    """What maps a marker's pose to the axle's: an LED pair's geometry or a tag's."""

    @property
    def axle_offset(self) -> tuple[float, float]: ...

    @property
    def heading_offset(self) -> float: ...


def _axle_pose(
    front: np.ndarray, back: np.ndarray, g: MountOffsets
) -> tuple[float, float, float]:
    d = front - back
    th = float(_wrap(math.atan2(d[1], d[0]) + g.heading_offset))
    c, s = math.cos(th), math.sin(th)
    mx, my = (front + back) / 2
    ox, oy = g.axle_offset
    return float(mx + c * ox - s * oy), float(my + s * ox + c * oy), th


@dataclass
class RemappedPoses:
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    separation: np.ndarray
    status: np.ndarray


def poses_from_pixels(
    camera: CameraModel,
    geometry: MarkerGeometry,
    u_front: Sequence[float] | np.ndarray,
    v_front: Sequence[float] | np.ndarray,
    u_back: Sequence[float] | np.ndarray,
    v_back: Sequence[float] | np.ndarray,
) -> RemappedPoses:
    """Re-map stored LED pixels through a (new) calibration, re-checking the LED separation.

    Rows without both LEDs' pixels are `missing`; rows whose separation fails
    under this calibration are `rejected`; the tracker's gating is not
    re-applied (a replay decides what to do with frames the tracker rejected).
    """
    height = geometry.height if geometry.height is not None else camera.marker_height
    if height is None:
        raise BadInput("the marker height is unknown: the camera file has no 'marker_height'.")
    uf, vf, ub, vb = (np.asarray(a, dtype=np.float64).ravel() for a in (u_front, v_front, u_back, v_back))
    n = uf.size
    front = camera.pixels_to_plane(np.column_stack([uf, vf]), height)
    back = camera.pixels_to_plane(np.column_stack([ub, vb]), height)
    d = front - back
    sep = np.hypot(d[:, 0], d[:, 1])
    th = _wrap(np.arctan2(d[:, 1], d[:, 0]) + geometry.heading_offset)
    c, s = np.cos(th), np.sin(th)
    mid = (front + back) / 2
    ox, oy = geometry.axle_offset
    x = mid[:, 0] + c * ox - s * oy
    y = mid[:, 1] + s * ox + c * oy
    status = np.full(n, "missing", dtype=object)
    seen = np.isfinite(sep)
    good = seen & (np.abs(sep - geometry.separation) <= geometry.separation_tolerance)
    status[seen] = "rejected"
    status[good] = "ok"
    nan = np.full(n, np.nan)
    return RemappedPoses(
        x=np.where(good, x, nan), y=np.where(good, y, nan), theta=np.where(good, th, nan),
        separation=sep, status=status,
    )
