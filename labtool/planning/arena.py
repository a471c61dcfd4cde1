"""The part of the floor the camera sees, where a calibration run must stay.

A robot that leaves the camera's field of view stops producing poses, and one
near the edge is seen through the worst part of the lens; so paths are checked
against the floor polygon the camera sees (at marker height) shrunk by a
margin, before the robot moves and again while it drives.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from labtool.vision.camera_model import CameraModel


@dataclass(frozen=True)
class Arena:
    """A simple polygon on the floor (metres, floor frame), vertices in order."""

    polygon: np.ndarray

    def __post_init__(self) -> None:
        poly = np.asarray(self.polygon, dtype=float).reshape(-1, 2)
        if len(poly) < 3 or not np.all(np.isfinite(poly)):
            raise ValueError("an arena needs at least three finite vertices")
        object.__setattr__(self, "polygon", poly)

    @classmethod
    def rectangle(cls, x_min: float, x_max: float, y_min: float, y_max: float) -> Arena:
        return cls(np.array([[x_min, y_min], [x_max, y_min], [x_max, y_max], [x_min, y_max]]))

    @classmethod
    def from_camera(
        cls, camera: CameraModel, height: float, *, inset_px: float = 2.0, per_edge: int = 16
    ) -> Arena:
        """The image border, mapped to the plane at `height` (lens distortion bends the edges)."""
        w, h = camera.image_size
        lo, hi_u, hi_v = inset_px, w - 1 - inset_px, h - 1 - inset_px
        s = np.linspace(0.0, 1.0, per_edge, endpoint=False)
        border = np.vstack(
            [
                np.column_stack([lo + s * (hi_u - lo), np.full_like(s, lo)]),
                np.column_stack([np.full_like(s, hi_u), lo + s * (hi_v - lo)]),
                np.column_stack([hi_u - s * (hi_u - lo), np.full_like(s, hi_v)]),
                np.column_stack([np.full_like(s, lo), hi_v - s * (hi_v - lo)]),
            ]
        )
        floor = camera.pixels_to_plane(border, height)
        floor = floor[np.all(np.isfinite(floor), axis=1)]
        return cls(floor)

    @property
    def centre(self) -> tuple[float, float]:
        c = self.polygon.mean(axis=0)
        return float(c[0]), float(c[1])

    @property
    def size(self) -> tuple[float, float]:
        span = np.ptp(self.polygon, axis=0)
        return float(span[0]), float(span[1])

    def clearance(self, x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
        """Signed distance to the border (m): positive inside, negative outside."""
        p = np.column_stack([np.atleast_1d(np.asarray(x, float)), np.atleast_1d(np.asarray(y, float))])
        a = self.polygon
        b = np.roll(a, -1, axis=0)
        ab = b - a
        ap = p[:, None, :] - a[None, :, :]
        frac = np.clip(np.einsum("nmk,mk->nm", ap, ab) / np.einsum("mk,mk->m", ab, ab), 0.0, 1.0)
        nearest = a[None] + frac[..., None] * ab[None]
        dist = np.min(np.linalg.norm(p[:, None, :] - nearest, axis=2), axis=1)
        # Even-odd rule for inside.
        yi, yj = a[:, 1][None], b[:, 1][None]
        xi, xj = a[:, 0][None], b[:, 0][None]
        py, px = p[:, 1][:, None], p[:, 0][:, None]
        crosses = ((yi > py) != (yj > py)) & (
            px < (xj - xi) * (py - yi) / np.where(yj != yi, yj - yi, 1e-300) + xi
        )
        inside = np.count_nonzero(crosses, axis=1) % 2 == 1
        return np.where(inside, dist, -dist)

    def contains(self, x: np.ndarray | float, y: np.ndarray | float, margin: float = 0.0) -> np.ndarray:
        return self.clearance(x, y) >= margin
