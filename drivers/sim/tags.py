"""Printed fiducial tags (ArUco, AprilTag) as the simulated camera sees them: on the robot, on the floor.

A tag is printed as OpenCV prints it (`cv2.aruco.generateImageMarker`: the id's cells inside a
one-cell black border) on white paper with a one-cell white margin, the quiet zone a detector
needs. It is rendered by inverse mapping with supersampling: each pixel's footprint is sampled
`supersample` x `supersample` times, every sample's ray meets the tag's plane, and the cell it
lands in gives ink or paper; the average is what a sensor integrates over a pixel. Blur, noise and
compression are applied by the camera afterwards, as in a real one.

Corner order is OpenCV's: corner 0 is the top-left of the printed image, then clockwise as
printed. Seen from above, the print lies unmirrored with its x axis (corner 0 to corner 1) along
the tag's heading, so the truth that a tracker must recover is `centre_heading`.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np

from drivers.sim.geometry import PinholeCamera, PlanePose, intersect_plane

Pose = tuple[float, float, float]

INK = 28.0  # grey level of the printed black under the lab's light
PAPER = 218.0  # and of the paper


@functools.lru_cache(maxsize=16)
def tag_cells(dictionary: str, tag_id: int) -> np.ndarray:
    """The tag as OpenCV prints it, one pixel a cell, border included (0 ink, 255 paper); read-only."""
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    cells = int(d.markerSize) + 2
    image = cv2.aruco.generateImageMarker(d, int(tag_id), cells, borderBits=1)
    image.flags.writeable = False
    return image


@dataclass(frozen=True)
class PrintedTag:
    """One tag lying flat at height `z`: its centre, its heading (x axis), the black square's side."""

    dictionary: str
    tag_id: int
    size: float
    x: float = 0.0
    y: float = 0.0
    heading: float = 0.0
    z: float = 0.0
    margin_cells: float = 1.0  # white paper around the black square, in cells

    @property
    def cells(self) -> np.ndarray:
        return tag_cells(self.dictionary, self.tag_id)

    @property
    def paper_half(self) -> float:
        """Half the side of the paper square (tag and margin), metres."""
        n = self.cells.shape[0]
        return self.size / 2 * (1 + 2 * self.margin_cells / n)

    def corners(self) -> np.ndarray:
        """World (x, y, z) of the black square's corners 0-3, OpenCV's order."""
        h = self.size / 2
        local = np.array([[-h, h], [h, h], [h, -h], [-h, -h]])
        c, s = math.cos(self.heading), math.sin(self.heading)
        xy = local @ np.array([[c, s], [-s, c]]) + [self.x, self.y]
        return np.column_stack([xy, np.full(4, self.z)])

    def paper_corners(self) -> np.ndarray:
        h = self.paper_half
        local = np.array([[-h, h], [h, h], [h, -h], [-h, -h]])
        c, s = math.cos(self.heading), math.sin(self.heading)
        xy = local @ np.array([[c, s], [-s, c]]) + [self.x, self.y]
        return np.column_stack([xy, np.full(4, self.z)])

    def shade(self, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Grey level at world (a, b) on the tag's plane, and whether the point is on its paper."""
        c, s = math.cos(self.heading), math.sin(self.heading)
        da, db = a - self.x, b - self.y
        p = c * da + s * db  # along the tag's x axis
        q = -s * da + c * db  # along its y axis (up in the print)
        cells = self.cells
        n = cells.shape[0]
        cell = self.size / n
        col = np.floor((p + self.size / 2) / cell).astype(np.int64)
        row = np.floor((self.size / 2 - q) / cell).astype(np.int64)
        inside = (col >= 0) & (col < n) & (row >= 0) & (row < n)
        ink = np.zeros(a.shape, dtype=bool)
        ink[inside] = cells[row[inside], col[inside]] < 128
        half = self.paper_half
        on_paper = (np.abs(p) <= half) & (np.abs(q) <= half)
        return np.where(ink, INK, PAPER), on_paper


@dataclass(frozen=True)
class TagMarker:
    """A tag stuck on the simulated robot's top, `height` above the floor.

    `axle_offset` is the vector from the tag's centre to the wheel-axle midpoint in the vehicle
    frame (forward, left), metres, and the tag's x axis is `yaw` radians left of the vehicle's
    heading: the same conventions as the LED marker's.
    """

    dictionary: str = "DICT_4X4_50"
    tag_id: int = 7
    size: float = 0.05
    height: float = 0.035
    axle_offset: tuple[float, float] = (0.0, 0.0)
    yaw: float = 0.0
    body_radius: float = 0.035  # Khepera II: 70 mm across
    body_bgr: tuple[float, float, float] = (32.0, 30.0, 30.0)

    @property
    def led_height(self) -> float:
        """The marker's plane, under the LED marker's name (the rig and the arena read it)."""
        return self.height

    def placed(self, pose: Pose) -> PrintedTag:
        """The printed tag where the robot at axle pose `pose` carries it."""
        x, y, th = pose
        c, s = math.cos(th), math.sin(th)
        ox, oy = self.axle_offset
        return PrintedTag(
            self.dictionary, self.tag_id, self.size,
            x - (c * ox - s * oy), y - (s * ox + c * oy), th + self.yaw, self.height,
        )

    def centre_heading(self, pose: Pose) -> Pose:
        """The truth a tag tracker must recover: the tag's centre and the heading of its x axis."""
        tag = self.placed(pose)
        return tag.x, tag.y, tag.heading


def render_tags(
    camera: PinholeCamera,
    region: np.ndarray,
    box: tuple[int, int, int, int],
    tags: list[PrintedTag],
    *,
    supersample: int = 4,
) -> np.ndarray:
    """`region` (the box's pixels, float BGR) with the tags painted in, each pixel supersampled.

    Where a sample misses every tag it keeps the pixel's own value, so the edge of the paper is
    anti-aliased like the cells; where tags overlap, the first listed is on top.
    """
    u0, u1, v0, v1 = box
    rays = camera.ray_grid()[v0:v1, u0:u1]
    d_du, d_dv = camera.ray_gradients()
    gu, gv = d_du[v0:v1, u0:u1], d_dv[v0:v1, u0:u1]
    offsets = (np.arange(supersample) + 0.5) / supersample - 0.5
    grey = np.zeros(rays.shape[:2])
    hits = np.zeros(rays.shape[:2])
    planes = {tag.z: PlanePose.world_plane(camera, tag.z) for tag in tags}
    for du in offsets:
        for dv in offsets:
            r = rays + du * gu + dv * gv
            taken = np.zeros(rays.shape[:2], dtype=bool)
            for tag in tags:
                a, b, valid = intersect_plane(r[..., 0], r[..., 1], planes[tag.z])
                value, on = tag.shade(a, b)
                on &= valid & ~taken
                grey += np.where(on, value, 0.0)
                taken |= on
            hits += taken
    n = supersample * supersample
    coverage = (hits / n)[..., None]
    tag_grey = np.divide(grey, hits, out=np.zeros_like(grey), where=hits > 0)[..., None]
    return region * (1 - coverage) + tag_grey * coverage


def tags_bbox(
    camera: PinholeCamera, tags: list[PrintedTag], margin: int
) -> tuple[int, int, int, int] | None:
    """The pixel box around the tags' paper, `margin` pixels wider, clipped to the image."""
    if not tags:
        return None
    pts = np.concatenate([t.paper_corners() for t in tags])
    uv = camera.project(pts)
    w, h = camera.image_size
    u0 = max(int(np.floor(uv[:, 0].min())) - margin, 0)
    u1 = min(int(np.ceil(uv[:, 0].max())) + margin + 1, w)
    v0 = max(int(np.floor(uv[:, 1].min())) - margin, 0)
    v1 = min(int(np.ceil(uv[:, 1].max())) + margin + 1, h)
    return (u0, u1, v0, v1) if u0 < u1 and v0 < v1 else None
