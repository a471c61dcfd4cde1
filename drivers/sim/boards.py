"""Calibration boards rendered by the simulated camera: checkerboards and textured boards (ChArUco).

Checker boards use an analytic box filter (exact edge positions without supersampling);
arbitrary textures are supersampled. `calibration_poses` gives tilted views covering the image.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from drivers.sim.geometry import PinholeCamera, PlanePose, intersect_plane, rotation_x, rotation_y, rotation_z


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
