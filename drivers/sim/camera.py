"""A simulated overhead camera that renders the simulated robot over a pre-rendered floor.

Its geometry (drivers/sim/geometry.py) is deliberately an independent implementation that never
imports labtool, so tests that track on its images check labtool's camera code against something
labtool did not write. A robot frame only re-renders the robot's bounding box over the floor, so
a full 1024x768 frame costs a few tens of milliseconds.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any, Protocol

import cv2
import numpy as np

from drivers.clock import Clock, SimulatedClock
from drivers.sim.geometry import _CACHED_CAMERAS, PinholeCamera, PlanePose, _read_only, intersect_plane
from drivers.sim.tags import PrintedTag, TagMarker, render_tags, tags_bbox

Pose = tuple[float, float, float]
PoseSource = Callable[[float], Pose]


class _WorldLike(Protocol):
    def advance_to(self, t: float) -> None: ...

    def pose(self) -> Pose: ...



@dataclass(frozen=True)
class LedMarker:
    """The two-LED marker on the simulated robot.

    `axle_offset` is the vector from the LED midpoint to the wheel-axle midpoint
    in the vehicle frame (forward, left), metres; the LEDs lie on a line `yaw`
    radians left of the vehicle's x axis (0: on it), the front one ahead.
    Colours are BGR amplitudes added to the scene.
    """

    led_height: float = 0.035
    separation: float = 0.04
    axle_offset: tuple[float, float] = (0.0, 0.0)
    yaw: float = 0.0
    front_bgr: tuple[float, float, float] = (20.0, 30.0, 215.0)
    back_bgr: tuple[float, float, float] = (30.0, 210.0, 20.0)
    led_sigma: float = 0.0025
    body_radius: float = 0.035  # Khepera II: 70 mm across
    body_bgr: tuple[float, float, float] = (32.0, 30.0, 30.0)

    def led_positions(self, pose: Pose) -> tuple[np.ndarray, np.ndarray]:
        """World (x, y, z) of the front and back LEDs for a true axle-midpoint pose."""
        x, y, th = pose
        c, s = math.cos(th), math.sin(th)
        ox, oy = self.axle_offset
        mx, my = x - (c * ox - s * oy), y - (s * ox + c * oy)
        half = self.separation / 2
        cl, sl = math.cos(th + self.yaw), math.sin(th + self.yaw)
        front = np.array([mx + cl * half, my + sl * half, self.led_height])
        back = np.array([mx - cl * half, my - sl * half, self.led_height])
        return front, back


@dataclass(frozen=True)
class Glow:
    """An extra light spot (a reflection, another robot's LED) at a world point."""

    x: float
    y: float
    z: float
    bgr: tuple[float, float, float]
    sigma: float = 0.002


def floor_texture(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """A grey, slightly tinted tiled floor: clutter for the tracker, no colour that looks like an LED."""
    base = 105 + 12 * np.sin(7.3 * x + 1.1) * np.sin(5.1 * y + 0.3) + 6 * np.sin(23 * x - 17 * y)
    tile = 0.25
    gx = np.abs(np.mod(x + tile / 2, tile) - tile / 2)
    gy = np.abs(np.mod(y + tile / 2, tile) - tile / 2)
    grout = np.exp(-0.5 * (np.minimum(gx, gy) / 0.002) ** 2)
    grey = base - 35 * grout
    tint = np.array([0.96, 1.0, 1.03])  # B, G, R
    return grey[..., None] * tint


@functools.lru_cache(maxsize=_CACHED_CAMERAS)
def _floor(
    camera: tuple[bytes, ...], image_size: tuple[int, int], blur_sigma: float
) -> tuple[np.ndarray, np.ndarray]:
    k, dist, r, t = (np.frombuffer(b) for b in camera)
    lens = PinholeCamera(k, dist, r, t, image_size)
    rays = lens.ray_grid()
    a, b, valid = intersect_plane(rays[..., 0], rays[..., 1], PlanePose.world_plane(lens, 0.0))
    sharp = np.where(valid[..., None], floor_texture(a, b), 0.0).astype(np.float32)
    blurred = cv2.GaussianBlur(sharp, (0, 0), blur_sigma) if blur_sigma > 0 else sharp
    return _read_only(sharp), _read_only(np.clip(np.rint(blurred), 0, 255).astype(np.uint8))


class SimCamera:
    """An overhead camera over the simulated world: yields (timestamp, BGR frame).

    Frames are exposed at t0 + k/fps on the injected clock and show the true
    pose at that instant; each is delivered, and stamped, `latency` seconds
    later (a camera whose stamps lag its exposure, which labtool.estimation.sync must
    recover). With `drop_rate` some frames never arrive. `next_capture()` says
    when the next frame will be delivered, so that an engine on a
    `SimulatedClock` can read it exactly when its loop reaches that time;
    `read()` waits on the clock for it (free with a `SimulatedClock`). A reader
    that falls more than a frame behind gets the newest frame, as from a
    camera with a one-frame buffer.

    The robot carries an `LedMarker` or a printed `TagMarker` (drivers/sim/tags.py);
    `floor_tags` lie still on the floor, painted into this camera's floor once;
    `jpeg_quality` passes every frame through a JPEG round trip, as an MJPG webcam.
    """

    def __init__(
        self,
        camera: PinholeCamera,
        pose_source: PoseSource | _WorldLike,
        marker: LedMarker | TagMarker | None = None,
        *,
        floor_tags: Iterable[PrintedTag] = (),
        jpeg_quality: int | None = None,
        clock: Clock | None = None,
        fps: float = 20.0,
        t0: float = 0.0,
        duration: float | None = None,
        latency: float = 0.0,
        drop_rate: float = 0.0,
        blur_sigma: float = 0.7,
        noise_sigma: float = 1.5,
        seed: int | None = None,
    ) -> None:
        if fps <= 0:
            raise ValueError("fps must be positive")
        if latency < 0 or not 0 <= drop_rate < 1:
            raise ValueError("latency must be >= 0 and drop_rate in [0, 1)")
        if jpeg_quality is not None and not 1 <= jpeg_quality <= 100:
            raise ValueError("jpeg_quality must be 1 to 100")
        self.camera = camera
        self.marker = marker or LedMarker()
        self.floor_tags = list(floor_tags)
        self.jpeg_quality = jpeg_quality
        self._pose_at = _as_pose_source(pose_source)
        self.clock: Clock = clock if clock is not None else SimulatedClock(t0)
        self.fps = float(fps)
        self.t0 = float(t0)
        self.duration = duration
        self.latency = float(latency)
        self.drop_rate = float(drop_rate)
        self.blur_sigma = float(blur_sigma)
        self.noise_sigma = float(noise_sigma)
        self._noise_bank: np.ndarray | None = None
        self._noise_bank_sigma: float | None = None
        seeds = np.random.SeedSequence(seed).spawn(2)
        self._rng = np.random.default_rng(seeds[0])  # image noise
        self._drop_rng = np.random.default_rng(seeds[1])  # which frames are lost
        self._k = 0  # index of the next exposure to consider
        self._next: int | None = None  # index of the next frame that will arrive
        self._ended = False
        self._closed = False
        self._floor_sharp, self._floor = self._render_floor()
        self.last_capture: tuple[float, Pose] | None = None
        self.frames_dropped = 0

    def _exposure(self, k: int) -> float:
        return self.t0 + k / self.fps

    def _schedule(self) -> None:
        while self._next is None and not self._ended:
            k = self._k
            self._k += 1
            if self.duration is not None and self._exposure(k) > self.t0 + self.duration + 1e-12:
                self._ended = True
            elif self.drop_rate > 0 and self._drop_rng.random() < self.drop_rate:
                self.frames_dropped += 1
            else:
                self._next = k

    def next_capture(self) -> float | None:
        """Delivery time (exposure + latency) of the next frame, None after the last one."""
        if self._closed:
            return None
        self._schedule()
        return None if self._next is None else self._exposure(self._next) + self.latency

    # CameraSource interface ---------------------------------------------------
    def read(self) -> tuple[float, np.ndarray] | None:
        if self._closed:
            return None
        self._schedule()
        if self._next is None:
            return None
        newest = math.floor((self.clock.now() - self.latency - self.t0) * self.fps + 1e-9)
        if newest > self._next:  # the reader fell behind: skip to the newest exposure
            self._k, self._next = newest, None
            self._schedule()
            if self._next is None:
                return None
        k, self._next = self._next, None
        t_exposure = self._exposure(k)
        t_stamp = t_exposure + self.latency
        self.clock.sleep(t_stamp - self.clock.now())
        pose = self._pose_at(t_exposure)
        frame = self.render(pose)
        self.last_capture = (t_exposure, pose)
        return t_stamp, frame

    def close(self) -> None:
        self._closed = True

    def __iter__(self) -> Iterator[tuple[float, np.ndarray]]:
        while (item := self.read()) is not None:
            yield item

    def __enter__(self) -> SimCamera:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # rendering ------------------------------------------------------------------
    def led_pixels(self, pose: Pose) -> tuple[np.ndarray, np.ndarray]:
        """True pixel positions (u, v) of the front and back LED centres."""
        front, back = self.marker.led_positions(pose)
        uv = self.camera.project(np.stack([front, back]))
        return uv[0], uv[1]

    def render(
        self,
        pose: Pose,
        *,
        hide: Iterable[str] = (),
        glows: Iterable[Glow] = (),
    ) -> np.ndarray:
        """One BGR frame of the robot at `pose`; `hide` in {'front', 'back'} covers an LED."""
        hidden = set(hide)
        m = self.marker
        lights: list[Glow] = []
        if isinstance(m, LedMarker):
            front, back = m.led_positions(pose)
            if "front" not in hidden:
                lights.append(Glow(*front, bgr=m.front_bgr, sigma=m.led_sigma))
            if "back" not in hidden:
                lights.append(Glow(*back, bgr=m.back_bgr, sigma=m.led_sigma))
        lights.extend(glows)
        frame = self._floor.copy()
        margin = math.ceil(3 * self.blur_sigma) + 3
        boxes = [self._robot_bbox(pose, 2 * margin)] + [self._glow_bbox(g, 2 * margin) for g in glows]
        for box in _merge_boxes([b for b in boxes if b is not None]):
            self._render_box(frame, box, pose, lights, margin)
        if self.noise_sigma > 0:
            frame = self._add_noise(frame)
        if self.jpeg_quality is not None:
            frame = compress(frame, self.jpeg_quality)
        return frame

    _NOISE_PAD = 61  # pixels of slack around the frame in the noise bank

    def _add_noise(self, frame: np.ndarray) -> np.ndarray:
        """Sensor noise, from a bank of pre-drawn noise at a random offset in it.

        Drawing 2.4 million normal numbers per 1024x768 frame cost ~40 ms, ten
        times the rendering itself; a window of a larger pre-drawn field at a
        random offset is as random to a tracker, and costs a few milliseconds.
        Noise is pre-rounded to integers: for an integer image, rounding the sum
        and adding rounded noise give the same pixels.
        """
        h, w = frame.shape[:2]
        pad = self._NOISE_PAD
        bank = self._noise_bank
        if bank is None or bank.shape[:2] != (h + pad, w + pad) or self._noise_bank_sigma != self.noise_sigma:
            field = self._rng.standard_normal((h + pad, w + pad, frame.shape[2]), dtype=np.float32)
            bank = np.rint(field * self.noise_sigma).astype(np.int16)
            self._noise_bank, self._noise_bank_sigma = bank, self.noise_sigma
        oy, ox = (int(v) for v in self._rng.integers(0, pad + 1, size=2))
        noisy = frame.astype(np.int16)
        noisy += bank[oy : oy + h, ox : ox + w]
        np.clip(noisy, 0, 255, out=noisy)
        return noisy.astype(np.uint8)

    def _render_floor(self) -> tuple[np.ndarray, np.ndarray]:
        """The empty floor, sharp (float) and as the camera sees it (blurred, 8 bit); read-only."""
        c = self.camera
        numbers = (c.K.tobytes(), c.dist.tobytes(), c.R.tobytes(), c.t.tobytes())
        sharp, seen = _floor(numbers, c.image_size, self.blur_sigma)
        box = tags_bbox(c, self.floor_tags, 2 * (math.ceil(3 * self.blur_sigma) + 3))
        if box is None:
            return sharp, seen
        # Tags lying on the floor are part of the floor: painted into this camera's own copy once.
        u0, u1, v0, v1 = box
        sharp = sharp.copy()
        region = sharp[v0:v1, u0:u1].astype(np.float64)
        sharp[v0:v1, u0:u1] = render_tags(c, region, box, self.floor_tags)
        blurred = cv2.GaussianBlur(sharp, (0, 0), self.blur_sigma) if self.blur_sigma > 0 else sharp
        return _read_only(sharp), _read_only(np.clip(np.rint(blurred), 0, 255).astype(np.uint8))

    def _bbox_of(self, pts: np.ndarray, margin: int) -> tuple[int, int, int, int] | None:
        uv = self.camera.project(pts)
        w, h = self.camera.image_size
        u0 = max(int(np.floor(uv[:, 0].min())) - margin, 0)
        u1 = min(int(np.ceil(uv[:, 0].max())) + margin + 1, w)
        v0 = max(int(np.floor(uv[:, 1].min())) - margin, 0)
        v1 = min(int(np.ceil(uv[:, 1].max())) + margin + 1, h)
        return (u0, u1, v0, v1) if u0 < u1 and v0 < v1 else None

    def _robot_bbox(self, pose: Pose, margin: int) -> tuple[int, int, int, int] | None:
        m = self.marker
        ang = np.linspace(0, 2 * math.pi, 16, endpoint=False)
        if isinstance(m, TagMarker):
            r = m.body_radius
            marks = m.placed(pose).paper_corners()
        else:
            r = m.body_radius + 4 * m.led_sigma
            marks = np.stack(m.led_positions(pose))
        ring = np.stack([pose[0] + r * np.cos(ang), pose[1] + r * np.sin(ang)], axis=1)
        pts = [np.column_stack([ring, np.full(16, z)]) for z in (0.0, m.led_height)]
        pts.append(marks)
        return self._bbox_of(np.concatenate(pts), margin)

    def _glow_bbox(self, g: Glow, margin: int) -> tuple[int, int, int, int] | None:
        r = 4 * g.sigma
        pts = np.array([[g.x + dx, g.y + dy, g.z] for dx in (-r, r) for dy in (-r, r)])
        return self._bbox_of(pts, margin)

    def _render_box(
        self,
        frame: np.ndarray,
        box: tuple[int, int, int, int],
        pose: Pose,
        lights: list[Glow],
        margin: int,
    ) -> None:
        u0, u1, v0, v1 = box
        rays = self.camera.ray_grid()[v0:v1, u0:u1]
        rx, ry = rays[..., 0], rays[..., 1]
        region = self._floor_sharp[v0:v1, u0:u1].astype(np.float64)
        m = self.marker
        # Robot body: the top disc at LED height (side walls are not modelled).
        a, b, valid = intersect_plane(rx, ry, PlanePose.world_plane(self.camera, m.led_height))
        on_body = valid & ((a - pose[0]) ** 2 + (b - pose[1]) ** 2 <= m.body_radius**2)
        region = np.where(on_body[..., None], np.asarray(m.body_bgr), region)
        if isinstance(m, TagMarker):
            region = render_tags(self.camera, region, (u0, u1, v0, v1), [m.placed(pose)])
        for g in lights:
            ga, gb, gvalid = intersect_plane(rx, ry, PlanePose.world_plane(self.camera, g.z))
            d2 = (ga - g.x) ** 2 + (gb - g.y) ** 2
            glow = np.where(gvalid, np.exp(-0.5 * d2 / g.sigma**2), 0.0)
            region = region + glow[..., None] * np.asarray(g.bgr)
        region = region.astype(np.float32)
        if self.blur_sigma > 0:
            region = cv2.GaussianBlur(region, (0, 0), self.blur_sigma)
        # Paste the interior only: the blur is wrong within `margin` of the box edge.
        w, h = self.camera.image_size
        i0 = 0 if u0 == 0 else margin
        j0 = 0 if v0 == 0 else margin
        i1 = (u1 - u0) if u1 == w else (u1 - u0) - margin
        j1 = (v1 - v0) if v1 == h else (v1 - v0) - margin
        if i0 < i1 and j0 < j1:
            frame[v0 + j0 : v0 + j1, u0 + i0 : u0 + i1] = np.clip(
                np.rint(region[j0:j1, i0:i1]), 0, 255
            ).astype(np.uint8)


def compress(frame: np.ndarray, quality: int) -> np.ndarray:
    """The frame through a JPEG round trip, as an MJPG webcam delivers it (8x8 blocks, chroma halved)."""
    ok, data = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise RuntimeError("OpenCV could not encode a JPEG frame")
    return cv2.imdecode(data, cv2.IMREAD_COLOR)


def _merge_boxes(boxes: list[tuple[int, int, int, int]]) -> list[tuple[int, int, int, int]]:
    """Merge overlapping boxes, so that no light is pasted over by a neighbouring box."""
    merged: list[tuple[int, int, int, int]] = []
    for box in boxes:
        cur = box
        changed = True
        while changed:
            changed = False
            for other in list(merged):
                if cur[0] < other[1] and other[0] < cur[1] and cur[2] < other[3] and other[2] < cur[3]:
                    merged.remove(other)
                    cur = (
                        min(cur[0], other[0]), max(cur[1], other[1]),
                        min(cur[2], other[2]), max(cur[3], other[3]),
                    )
                    changed = True
        merged.append(cur)
    return merged


def _as_pose_source(source: PoseSource | _WorldLike | Any) -> PoseSource:
    """Accept a callable t -> pose, or a World (its exact past pose, or advanced to t)."""
    if hasattr(source, "pose_at"):
        return lambda t: tuple(float(v) for v in source.pose_at(t))  # type: ignore[return-value]
    if hasattr(source, "advance_to") and hasattr(source, "pose"):
        world = source

        def from_world(t: float) -> Pose:
            world.advance_to(t)
            x, y, th = world.pose()
            return (float(x), float(y), float(th))

        return from_world
    if callable(source):
        return source
    raise TypeError("pose_source must be a callable t -> (x, y, theta) or a World")
