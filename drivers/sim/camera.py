"""A simulated overhead camera that renders the simulated robot, and calibration boards for tests.

This is deliberately an independent implementation of the camera geometry:
it never imports labtool, projects with `cv2.projectPoints`, and inverts the
lens with its own Newton iteration, so tests that calibrate, map and track on
its images check labtool's camera code against something labtool did not
write.

Images are rendered by inverse mapping: every pixel centre is turned into a ray
(cached per lens and shared by the cameras of a process that have the same one, since rays do
not depend on the scene), the ray is intersected with a textured plane, and the texture is
evaluated there. Checker
boards use an analytic box filter (exact edge positions without
supersampling); arbitrary textures (ChArUco) are supersampled. A robot frame
only re-renders the robot's bounding box over a pre-rendered floor, so a full
1024x768 frame costs a few tens of milliseconds.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any, Protocol

import cv2
import numpy as np

from drivers.clock import Clock, SimulatedClock

Pose = tuple[float, float, float]
PoseSource = Callable[[float], Pose]


class _WorldLike(Protocol):
    def advance_to(self, t: float) -> None: ...

    def pose(self) -> Pose: ...


# --------------------------------------------------------------------------- geometry


def rotation_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rotation_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rotation_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass
class PinholeCamera:
    """Intrinsics K, OpenCV distortion (k1, k2, p1, p2, k3) and world-to-camera pose R, t.

    Pixel centres are at integer coordinates, as in OpenCV. The world frame is
    the floor frame: z up, metres.
    """

    K: np.ndarray
    dist: np.ndarray
    R: np.ndarray
    t: np.ndarray
    image_size: tuple[int, int]
    _rays: np.ndarray | None = field(default=None, init=False, repr=False)
    _ray_grad: tuple[np.ndarray, np.ndarray] | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        self.K = np.asarray(self.K, dtype=np.float64).reshape(3, 3)
        d = np.zeros(5)
        given = np.asarray(self.dist, dtype=np.float64).ravel()
        d[: min(5, given.size)] = given[:5]
        self.dist = d
        self.R = np.asarray(self.R, dtype=np.float64).reshape(3, 3)
        self.t = np.asarray(self.t, dtype=np.float64).reshape(3)
        self.image_size = (int(self.image_size[0]), int(self.image_size[1]))

    @classmethod
    def overhead(
        cls,
        *,
        image_size: tuple[int, int] = (1024, 768),
        f: float = 1100.0,
        k1: float = -0.2,
        dist: Iterable[float] | None = None,
        height: float = 2.0,
        centre: tuple[float, float] = (0.0, 0.0),
        roll: float = 0.0,
        pitch: float = 0.0,
        yaw: float = 0.0,
        principal_point: tuple[float, float] | None = None,
    ) -> PinholeCamera:
        """A camera `height` m above (centre), looking down, image x along floor x when level."""
        w, h = image_size
        cx, cy = principal_point if principal_point is not None else ((w - 1) / 2, (h - 1) / 2)
        K = np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])
        d = np.array(list(dist) if dist is not None else [k1, 0.0, 0.0, 0.0, 0.0], dtype=float)
        # Camera-to-world: looking straight down (camera z = world -z, camera y = world -y),
        # then tilted by roll/pitch/yaw about the world axes.
        down = np.diag([1.0, -1.0, -1.0])
        r_wc = rotation_z(yaw) @ rotation_y(pitch) @ rotation_x(roll) @ down
        centre_w = np.array([centre[0], centre[1], height])
        R = r_wc.T
        return cls(K=K, dist=d, R=R, t=-R @ centre_w, image_size=image_size)

    @property
    def centre(self) -> np.ndarray:
        """Camera centre in world coordinates."""
        return -self.R.T @ self.t

    def project(self, points_world: np.ndarray) -> np.ndarray:
        """World points (N,3) to pixels (N,2) through `cv2.projectPoints` (the ground truth)."""
        pts = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
        rvec, _ = cv2.Rodrigues(self.R)
        uv, _ = cv2.projectPoints(pts, rvec, self.t, self.K, self.dist)
        return uv.reshape(-1, 2)

    def distort_normalised(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        k1, k2, p1, p2, k3 = self.dist
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        return xd, yd

    def undistort_normalised(
        self, xd: np.ndarray, yd: np.ndarray, iterations: int = 8
    ) -> tuple[np.ndarray, np.ndarray]:
        """Invert the lens by Newton's method (quadratic convergence, unlike OpenCV's fixed point)."""
        k1, k2, p1, p2, k3 = self.dist
        x = np.array(xd, dtype=np.float64, copy=True)
        y = np.array(yd, dtype=np.float64, copy=True)
        for _ in range(iterations):
            r2 = x * x + y * y
            radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
            dradial = k1 + r2 * (2 * k2 + 3 * k3 * r2)
            fx = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) - xd
            fy = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y - yd
            j11 = radial + 2 * x * x * dradial + 2 * p1 * y + 6 * p2 * x
            j12 = 2 * x * y * dradial + 2 * p1 * x + 2 * p2 * y
            j21 = 2 * x * y * dradial + 2 * p1 * x + 2 * p2 * y
            j22 = radial + 2 * y * y * dradial + 6 * p1 * y + 2 * p2 * x
            det = j11 * j22 - j12 * j21
            x = x - (j22 * fx - j12 * fy) / det
            y = y - (j11 * fy - j21 * fx) / det
        return x, y

    def pixel_rays(self, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Undistorted normalised coordinates (x, y) of the rays through pixels (u, v)."""
        fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
        skew = self.K[0, 1]
        yd = (np.asarray(v, dtype=np.float64) - cy) / fy
        xd = (np.asarray(u, dtype=np.float64) - cx - skew * yd) / fx
        return self.undistort_normalised(xd, yd)

    def ray_grid(self) -> np.ndarray:
        """(H, W, 2) normalised rays of every pixel centre, computed once per lens (read-only)."""
        if self._rays is None:
            self._rays = _ray_grid(self.K.tobytes(), self.dist.tobytes(), self.image_size)
        return self._rays

    def ray_gradients(self) -> tuple[np.ndarray, np.ndarray]:
        """d(ray)/du and d(ray)/dv on the pixel grid, for sub-pixel supersampling."""
        if self._ray_grad is None:
            grid = self.ray_grid()
            d_dv, d_du = np.gradient(grid, axis=(0, 1))
            self._ray_grad = (d_du, d_dv)
        return self._ray_grad


# Rays and the floor depend on the camera alone, not on the scene, and the Newton inversion of the
# lens over every pixel is most of the cost of opening a simulated camera (0.3 s at 640x480). A
# process opens many with the same camera (tests, the benchmarks, the app's runs one after another),
# so the last few are kept, keyed by the exact bytes of the camera's numbers, and shared read-only.
_CACHED_CAMERAS = 4


@functools.lru_cache(maxsize=_CACHED_CAMERAS)
def _ray_grid(k: bytes, dist: bytes, image_size: tuple[int, int]) -> np.ndarray:
    lens = PinholeCamera(np.frombuffer(k), np.frombuffer(dist), np.eye(3), np.zeros(3), image_size)
    w, h = image_size
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    x, y = lens.pixel_rays(u, v)
    return _read_only(np.stack([x, y], axis=-1))


def _read_only(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


@dataclass(frozen=True)
class PlanePose:
    """A plane in camera coordinates: origin and two orthonormal in-plane axes."""

    origin: np.ndarray
    axis_a: np.ndarray
    axis_b: np.ndarray

    @classmethod
    def from_rt(cls, R: np.ndarray, t: np.ndarray) -> PlanePose:
        """Plane frame -> camera: columns of R are the plane axes, t its origin."""
        R = np.asarray(R, dtype=float)
        return cls(np.asarray(t, dtype=float).reshape(3), R[:, 0].copy(), R[:, 1].copy())

    @classmethod
    def world_plane(cls, camera: PinholeCamera, height: float) -> PlanePose:
        """The horizontal world plane z = height, seen from `camera`."""
        return cls(camera.R @ np.array([0.0, 0.0, height]) + camera.t, camera.R[:, 0], camera.R[:, 1])

    def to_camera(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Plane coordinates (N,) (N,) to camera-frame points (N,3)."""
        return (
            self.origin[None, :]
            + np.asarray(a)[:, None] * self.axis_a[None, :]
            + np.asarray(b)[:, None] * self.axis_b[None, :]
        )


def intersect_plane(
    rays_x: np.ndarray, rays_y: np.ndarray, plane: PlanePose
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Plane coordinates (a, b) where the rays (x, y, 1) meet the plane, and a validity mask."""
    n = np.cross(plane.axis_a, plane.axis_b)
    denom = n[0] * rays_x + n[1] * rays_y + n[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = float(n @ plane.origin) / denom
    valid = np.isfinite(s) & (s > 0)
    s = np.where(valid, s, 0.0)
    px = s * rays_x - plane.origin[0]
    py = s * rays_y - plane.origin[1]
    pz = s - plane.origin[2]
    a = px * plane.axis_a[0] + py * plane.axis_a[1] + pz * plane.axis_a[2]
    b = px * plane.axis_b[0] + py * plane.axis_b[1] + pz * plane.axis_b[2]
    return a, b, valid


# --------------------------------------------------------------------------- boards


def _box_fraction(u: np.ndarray, w: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Fraction of the interval [u - w/2, u + w/2] inside [lo, hi]."""
    return np.clip((np.minimum(u + w / 2, hi) - np.maximum(u - w / 2, lo)) / w, 0.0, 1.0)


def _filtered_square_wave(u: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Box-filtered +1/-1 square wave (+1 on even integer cells): exact edges without aliasing."""

    def tri(x: np.ndarray) -> np.ndarray:
        return 1.0 - np.abs(np.mod(x, 2.0) - 1.0)

    return (tri(u + w / 2) - tri(u - w / 2)) / w


@dataclass(frozen=True)
class CheckerBoard:
    """A chessboard with cols x rows inner corners (OpenCV's count) and a white margin.

    Board coordinates: inner corner (i, j) at (i*square, j*square, 0); the square
    diagonally outside corner (0, 0) is dark, so a board with cols + rows odd has
    one unambiguous origin.
    """

    cols: int
    rows: int
    square: float
    margin: float = 0.5  # white border, in squares
    dark: float = 30.0
    light: float = 220.0
    outside: float = 120.0

    def corners(self) -> np.ndarray:
        """Inner corners (N,3), row by row (j outer, i inner), as OpenCV orders them."""
        j, i = np.mgrid[0 : self.rows, 0 : self.cols]
        return np.stack(
            [i.ravel() * self.square, j.ravel() * self.square, np.zeros(i.size)], axis=1
        )

    def extent(self) -> tuple[float, float, float, float]:
        """(a0, a1, b0, b1) of the whole board including its margin, metres."""
        m = (1 + self.margin) * self.square
        return (-m, self.cols * self.square + m - self.square, -m, self.rows * self.square + m - self.square)

    def shade(self, a: np.ndarray, b: np.ndarray, wa: np.ndarray, wb: np.ndarray) -> np.ndarray:
        """Grey level at board coordinates (a, b) with pixel footprints (wa, wb), all metres."""
        s = self.square
        u, v = a / s + 1.0, b / s + 1.0
        wu, wv = np.maximum(wa / s, 1e-6), np.maximum(wb / s, 1e-6)
        checker = 0.5 + 0.5 * _filtered_square_wave(u, wu) * _filtered_square_wave(v, wv)
        inside = _box_fraction(u, wu, 0, self.cols + 1) * _box_fraction(v, wv, 0, self.rows + 1)
        m = self.margin
        on_board = _box_fraction(u, wu, -m, self.cols + 1 + m) * _box_fraction(
            v, wv, -m, self.rows + 1 + m
        )
        board = self.light + (self.dark - self.light) * checker
        value = inside * board + (on_board - inside) * self.light
        return value + (1 - on_board) * self.outside


@dataclass(frozen=True)
class TextureBoard:
    """A planar board given as a picture, e.g. `cv2.aruco.CharucoBoard.generateImage`.

    The picture is seen unmirrored from the +z side of the board frame (a to
    the right, b up): texture pixel (col, row) covers a in [col, col+1) *
    pixel_size and b in [H-row-1, H-row) * pixel_size, H the picture's height.
    """

    texture: np.ndarray
    pixel_size: float
    outside: float = 120.0

    def extent(self) -> tuple[float, float, float, float]:
        th, tw = self.texture.shape[:2]
        return (0.0, tw * self.pixel_size, 0.0, th * self.pixel_size)


def render_plane(
    camera: PinholeCamera,
    plane: PlanePose,
    board: CheckerBoard | TextureBoard,
    *,
    background: np.ndarray | None = None,
    supersample: int = 4,
    blur_sigma: float = 0.6,
    noise_sigma: float = 1.0,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """Render a board pose seen by `camera` into a grey uint8 image of camera.image_size."""
    w, h = camera.image_size
    rng = rng if rng is not None else np.random.default_rng(0)
    out = (
        np.full((h, w), board.outside, dtype=np.float64)
        if background is None
        else background.astype(np.float64)
    )
    box = _board_bbox(camera, plane, board)
    if box is not None:
        u0, u1, v0, v1 = box
        rays = camera.ray_grid()[v0:v1, u0:u1]
        if isinstance(board, CheckerBoard):
            a, b, valid = intersect_plane(rays[..., 0], rays[..., 1], plane)
            da_dv, da_du = np.gradient(a)
            db_dv, db_du = np.gradient(b)
            wa = np.abs(da_du) + np.abs(da_dv)
            wb = np.abs(db_du) + np.abs(db_dv)
            value = board.shade(a, b, wa, wb)
        else:
            value, valid = _supersample_texture(camera, plane, board, rays, box, supersample)
        region = out[v0:v1, u0:u1]
        out[v0:v1, u0:u1] = np.where(valid, value, region)
    if blur_sigma > 0:
        out = cv2.GaussianBlur(out, (0, 0), blur_sigma)
    if noise_sigma > 0:
        out = out + rng.normal(0.0, noise_sigma, out.shape)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def _board_bbox(
    camera: PinholeCamera, plane: PlanePose, board: CheckerBoard | TextureBoard
) -> tuple[int, int, int, int] | None:
    a0, a1, b0, b1 = board.extent()
    # Sample the border densely: distortion bends straight edges.
    s = np.linspace(0, 1, 33)
    a = np.concatenate([a0 + (a1 - a0) * s, np.full_like(s, a1), a1 - (a1 - a0) * s, np.full_like(s, a0)])
    b = np.concatenate([np.full_like(s, b0), b0 + (b1 - b0) * s, np.full_like(s, b1), b1 - (b1 - b0) * s])
    pts = plane.to_camera(a, b)
    if np.any(pts[:, 2] <= 1e-6):
        w, h = camera.image_size
        return (0, w, 0, h)
    rvec = np.zeros(3)
    uv, _ = cv2.projectPoints(pts, rvec, np.zeros(3), camera.K, camera.dist)
    uv = uv.reshape(-1, 2)
    w, h = camera.image_size
    u0 = max(int(np.floor(uv[:, 0].min())) - 3, 0)
    u1 = min(int(np.ceil(uv[:, 0].max())) + 4, w)
    v0 = max(int(np.floor(uv[:, 1].min())) - 3, 0)
    v1 = min(int(np.ceil(uv[:, 1].max())) + 4, h)
    if u0 >= u1 or v0 >= v1:
        return None
    return (u0, u1, v0, v1)


def _supersample_texture(
    camera: PinholeCamera,
    plane: PlanePose,
    board: TextureBoard,
    rays: np.ndarray,
    box: tuple[int, int, int, int],
    n: int,
) -> tuple[np.ndarray, np.ndarray]:
    u0, u1, v0, v1 = box
    d_du, d_dv = camera.ray_gradients()
    gu, gv = d_du[v0:v1, u0:u1], d_dv[v0:v1, u0:u1]
    tex = board.texture.astype(np.float32)
    if tex.ndim == 3:
        tex = cv2.cvtColor(tex, cv2.COLOR_BGR2GRAY)
    acc = np.zeros(rays.shape[:2])
    valid_all = np.ones(rays.shape[:2], dtype=bool)
    offsets = (np.arange(n) + 0.5) / n - 0.5
    th, tw = tex.shape
    for du in offsets:
        for dv in offsets:
            r = rays + du * gu + dv * gv
            a, b, valid = intersect_plane(r[..., 0], r[..., 1], plane)
            # Texture pixel centres are at (col + 0.5) * pixel_size, rows counted from the top.
            mx = (a / board.pixel_size - 0.5).astype(np.float32)
            my = (th - b / board.pixel_size - 0.5).astype(np.float32)
            sample = cv2.remap(
                tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                borderValue=float(board.outside),
            )
            inside = (mx >= -0.5) & (mx <= tw - 0.5) & (my >= -0.5) & (my <= th - 0.5)
            acc += np.where(inside, sample, board.outside)
            valid_all &= valid
    return acc / (n * n), valid_all


def calibration_poses(
    camera: PinholeCamera,
    board: CheckerBoard | TextureBoard,
    n: int,
    *,
    seed: int = 0,
    distance: tuple[float, float] = (0.45, 0.75),
    max_tilt: float = 0.6,
    margin_px: float = 12.0,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """n board-to-camera poses, tilted various ways, whose boards lie wholly inside the image.

    Board centres are aimed at image points spread over a grid (a good
    calibration set covers the whole image, corners included).
    """
    rng = np.random.default_rng(seed)
    w, h = camera.image_size
    a0, a1, b0, b1 = board.extent()
    centre = ((a0 + a1) / 2, (b0 + b1) / 2)
    grid = [(gx, gy) for gy in (0.22, 0.5, 0.78) for gx in (0.2, 0.5, 0.8)]
    corners = np.array([[a0, b0, 0], [a1, b0, 0], [a1, b1, 0], [a0, b1, 0]], dtype=float)
    poses: list[tuple[np.ndarray, np.ndarray]] = []
    for k in range(n):
        gx, gy = grid[k % len(grid)]
        for _ in range(200):
            u = (gx + rng.uniform(-0.08, 0.08)) * w
            v = (gy + rng.uniform(-0.08, 0.08)) * h
            d = rng.uniform(*distance)
            x, y = camera.pixel_rays(np.array([u]), np.array([v]))
            ray = np.array([x[0], y[0], 1.0])
            target = ray / np.linalg.norm(ray) * d
            tilt = max_tilt * rng.uniform(0.4, 1.0)
            direction = rng.uniform(0, 2 * math.pi)
            R = (
                rotation_x(math.pi + tilt * math.cos(direction))
                @ rotation_y(tilt * math.sin(direction))
                @ rotation_z(rng.uniform(-0.4, 0.4))
            )
            t = target - R @ np.array([centre[0], centre[1], 0.0])
            pts = corners @ R.T + t
            if np.any(pts[:, 2] <= 0.05):
                continue
            uv, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), camera.K, camera.dist)
            uv = uv.reshape(-1, 2)
            inside = (uv[:, 0] > margin_px) & (uv[:, 0] < w - 1 - margin_px)
            inside &= (uv[:, 1] > margin_px) & (uv[:, 1] < h - 1 - margin_px)
            if np.all(inside):
                poses.append((R, t))
                break
        else:
            raise ValueError("no board pose fits in the image: use a smaller board or a longer distance")
    return poses


# --------------------------------------------------------------------------- robot frames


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
    """

    def __init__(
        self,
        camera: PinholeCamera,
        pose_source: PoseSource | _WorldLike,
        marker: LedMarker | None = None,
        *,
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
        self.camera = camera
        self.marker = marker or LedMarker()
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
        front, back = m.led_positions(pose)
        lights: list[Glow] = []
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
        return _floor(numbers, c.image_size, self.blur_sigma)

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
        r = m.body_radius + 4 * m.led_sigma
        ring = np.stack([pose[0] + r * np.cos(ang), pose[1] + r * np.sin(ang)], axis=1)
        front, back = m.led_positions(pose)
        pts = [np.column_stack([ring, np.full(16, z)]) for z in (0.0, m.led_height)]
        pts.append(np.stack([front, back]))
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
