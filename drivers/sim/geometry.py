"""The simulated camera's geometry: a pinhole camera with OpenCV's lens model, its rays, planes seen by it.

An independent implementation of the camera geometry: it never imports labtool, projects with
`cv2.projectPoints`, and inverts the lens with its own Newton iteration, so tests that calibrate,
map and track on its images check labtool's camera code against something labtool did not write.
Images are rendered by inverse mapping: every pixel centre is turned into a ray (cached per lens
and shared by the cameras of a process that have the same one, since rays do not depend on the
scene), the ray is intersected with a textured plane, and the texture is evaluated there.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterable
from dataclasses import dataclass, field

import cv2
import numpy as np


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
