"""The floor pose from a board lying on the floor or from surveyed floor points, intrinsics held fixed.

Its error is measured on points held out of the fit, in millimetres.
"""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from labtool.errors import BadInput
from labtool.files.reading import read_text
from labtool.vision.calibration.boards import BoardView
from labtool.vision.calibration.intrinsics import image_coverage
from labtool.vision.camera_model import CameraModel

MAX_POINTS_BYTES = 16 << 20  # a CSV of surveyed floor points


@dataclass
class FloorCalibration:
    camera: CameraModel
    rms_px: float
    floor_error_m: float | None
    floor_error_max_m: float | None
    n_points: int
    folds: int
    source: str
    centre_std: np.ndarray  # standard deviation of the camera centre (x, y, z), metres
    coverage: float  # fraction of the image inside the floor points' outline
    warnings: list[str] = field(default_factory=list)

    def report(self) -> str:
        lines = [f"floor pose from {self.source} ({self.n_points} points)"]
        lines.append(f"reprojection RMS: {self.rms_px:.3f} px")
        if self.floor_error_m is not None and self.floor_error_max_m is not None:
            lines.append(
                f"floor error on held-out points: {1000 * self.floor_error_m:.2f} mm RMS, "
                f"{1000 * self.floor_error_max_m:.2f} mm max ({self.folds}-fold)"
            )
        lines.append(_describe_pose(self.camera))
        sx, sy, sz = 1000 * self.centre_std
        lines.append(f"  camera centre std: ({sx:.2f}, {sy:.2f}, {sz:.2f}) mm")
        lines.append(f"coverage: the floor points span {100 * self.coverage:.0f} % of the image")
        lines += [f"warning: {w}" for w in self.warnings]
        return "\n".join(lines)


def _describe_pose(camera: CameraModel) -> str:
    c = camera.camera_centre()
    assert camera.R is not None
    axis = camera.R.T @ np.array([0.0, 0.0, 1.0])
    tilt = math.degrees(math.acos(max(-1.0, min(1.0, -axis[2]))))
    text = f"camera centre: {c[2]:.3f} m above the floor at ({c[0]:.3f}, {c[1]:.3f}) m; tilt {tilt:.1f}°"
    if camera.marker_height is not None:
        text += f"; marker height {1000 * camera.marker_height:.1f} mm"
    return text


def solve_floor_pose(
    camera: CameraModel, pixels: np.ndarray, points: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Floor-to-camera (R, t) from floor points (N,3) and their pixels: IPPE, then LM refinement."""
    # OpenCV refuses strided views (e.g. columns sliced out of a CSV table): copy.
    pixels = np.ascontiguousarray(pixels, dtype=np.float64).reshape(-1, 1, 2)
    points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    if len(points) < 4:
        raise BadInput(f"need at least 4 floor points for the floor pose, got {len(points)}.")
    z = points[:, 2]
    coplanar = np.ptp(z) < 1e-9
    if coplanar:
        flat = np.column_stack([points[:, :2], np.zeros(len(points))])
        ok, rvec, tvec = cv2.solvePnP(flat, pixels, camera.K, camera.dist, flags=cv2.SOLVEPNP_IPPE)
        if ok:
            rvec, tvec = cv2.solvePnPRefineLM(flat, pixels, camera.K, camera.dist, rvec, tvec)
    else:
        flat = points
        ok, rvec, tvec = cv2.solvePnP(flat, pixels, camera.K, camera.dist, flags=cv2.SOLVEPNP_SQPNP)
        if ok:
            rvec, tvec = cv2.solvePnPRefineLM(flat, pixels, camera.K, camera.dist, rvec, tvec)
    if not ok:
        raise BadInput("the floor pose could not be solved: check that the points are not collinear.")
    R, _ = cv2.Rodrigues(rvec)
    t = np.asarray(tvec, dtype=np.float64).ravel()
    if coplanar:
        # The pose was solved for the plane z = z0; move the origin back down to the floor.
        t = t - R @ np.array([0.0, 0.0, z[0]])
    return R, t


def _held_out_error(
    pixels: np.ndarray,
    points: np.ndarray,
    fit: Callable[[np.ndarray], CameraModel],
    max_folds: int = 8,
) -> tuple[float | None, float | None, int]:
    """k-fold cross-validated floor mapping error (RMS, max), metres; folds interleave the points."""
    n = len(points)
    folds = min(n, max_folds)
    if n < 5:
        return None, None, 0
    errors = np.zeros(n)
    for k in range(folds):
        test = np.arange(n) % folds == k
        cam = fit(~test)
        mapped = np.vstack(
            [cam.pixels_to_plane(pixels[i : i + 1], points[i, 2]) for i in np.flatnonzero(test)]
        )
        errors[test] = np.linalg.norm(mapped - points[test, :2], axis=1)
    if not np.all(np.isfinite(errors)):
        return math.inf, math.inf, folds
    return float(np.sqrt(np.mean(errors**2))), float(errors.max()), folds


def _centre_std(camera: CameraModel, pixels: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Standard deviation of the camera centre from the pose fit's Jacobian and residuals."""
    assert camera.R is not None and camera.t is not None
    rvec = cv2.Rodrigues(camera.R)[0].ravel()
    pts = np.ascontiguousarray(points, dtype=np.float64)
    uv, jac = cv2.projectPoints(pts, rvec, camera.t, camera.K, camera.dist)
    r = (uv.reshape(-1, 2) - pixels).ravel()
    J = jac[:, :6]
    dof = max(1, r.size - 6)
    cov = np.linalg.pinv(J.T @ J) * float(r @ r) / dof

    def centre(x: np.ndarray) -> np.ndarray:
        return -cv2.Rodrigues(x[:3])[0].T @ x[3:]

    x0 = np.concatenate([rvec, camera.t])
    G = np.zeros((3, 6))
    for i in range(6):
        dx = np.zeros(6)
        dx[i] = 1e-7
        G[:, i] = (centre(x0 + dx) - centre(x0 - dx)) / 2e-7
    return np.sqrt(np.clip(np.diag(G @ cov @ G.T), 0, None))


def _reprojection_rms(camera: CameraModel, pixels: np.ndarray, points: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((camera.project(points) - pixels) ** 2, axis=1))))


def floor_from_points(
    camera: CameraModel,
    pixels: np.ndarray,
    points: np.ndarray,
    *,
    marker_height: float | None = None,
    source: str = "surveyed points",
) -> FloorCalibration:
    """The floor pose from floor points (N,2 or N,3, metres) and their pixels (N,2), K fixed."""
    pixels = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
    points = _as_points3(points)
    if len(pixels) != len(points):
        raise BadInput(f"{source}: {len(pixels)} pixels but {len(points)} floor points.")
    R, t = solve_floor_pose(camera, pixels, points)

    def fit(mask: np.ndarray) -> CameraModel:
        return camera.with_floor(*solve_floor_pose(camera, pixels[mask], points[mask]))

    rms_err, max_err, folds = _held_out_error(pixels, points, fit)
    warnings = []
    if rms_err is None:
        warnings.append(
            f"with {len(points)} points nothing is left to measure the floor error: survey at least 6."
        )
    coverage, _ = image_coverage([BoardView(source, camera.image_size, pixels, points)], camera.image_size)
    if coverage < 0.03:  # an A4 board seen from 2 m: about 1 %
        warnings.append(
            f"the floor points span only {100 * coverage:.0f} % of the image: away from them the "
            "mapping rests on the intrinsics alone; a larger board or more spread points help."
        )
    result = camera.with_floor(R, t, marker_height=marker_height)
    result.floor_error_m = rms_err  # never a previous floor step's figure
    return FloorCalibration(
        camera=result,
        rms_px=_reprojection_rms(result, pixels, points),
        floor_error_m=rms_err,
        floor_error_max_m=max_err,
        n_points=len(points),
        folds=folds,
        source=source,
        centre_std=_centre_std(result, pixels, points),
        coverage=coverage,
        warnings=warnings,
    )


def floor_from_view(
    camera: CameraModel,
    view: BoardView,
    *,
    board_thickness: float = 0.0,
    marker_height: float | None = None,
) -> FloorCalibration:
    """The floor pose from a board lying on the floor; the board defines the floor frame."""
    if view.image_size != camera.image_size:
        raise BadInput(
            f"{view.name} is {view.image_size[0]}x{view.image_size[1]} but the camera was "
            f"calibrated at {camera.image_size[0]}x{camera.image_size[1]}."
        )
    points = view.object_points.copy()
    points[:, 2] = board_thickness
    result = floor_from_points(
        camera, view.image_points, points, marker_height=marker_height, source=f"the board in {view.name}"
    )
    if view.ambiguous_origin:
        result.warnings.append(
            "the board looks the same turned by 180° (COLS + ROWS is even), so the floor origin "
            "is the corner nearer the image's top-left; a board with COLS + ROWS odd avoids this."
        )
    return result


def _as_points3(points: np.ndarray) -> np.ndarray:
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] not in (2, 3):
        raise BadInput("floor points must be given as x, y (and optionally z) in metres.")
    if points.shape[1] == 2:
        points = np.column_stack([points, np.zeros(len(points))])
    return points


def load_floor_points(path: str | os.PathLike[str]) -> tuple[np.ndarray, np.ndarray]:
    """Surveyed floor points from a CSV with columns x,y,u,v (and optionally z): metres, pixels."""
    p = Path(path)
    text = read_text(p, limit=MAX_POINTS_BYTES, what="CSV of floor points")
    reader = csv.reader(text.splitlines())
    try:
        header = [h.strip().lower() for h in next(reader)]
    except StopIteration:
        raise BadInput(f"{p}: empty file; expected a header x,y,u,v.") from None
    missing = [c for c in ("x", "y", "u", "v") if c not in header]
    if missing:
        raise BadInput(f"{p}, line 1: missing column(s) {', '.join(missing)} (header x,y,u,v[,z]).")
    cols = ["x", "y", "z", "u", "v"] if "z" in header else ["x", "y", "u", "v"]
    idx = [header.index(c) for c in cols]
    rows = []
    for lineno, row in enumerate(reader, start=2):
        if not row or all(not c.strip() for c in row):
            continue
        try:
            values = [float(row[i]) for i in idx]
        except (IndexError, ValueError):
            raise BadInput(f"{p}, line {lineno}: expected numbers in columns {','.join(cols)}.") from None
        if not all(math.isfinite(v) for v in values):
            raise BadInput(f"{p}, line {lineno}: non-finite number.")
        rows.append(values)
    if not rows:
        raise BadInput(f"{p}: no floor points.")
    a = np.array(rows)
    if "z" in header:
        return a[:, 3:5].copy(), a[:, 0:3].copy()
    return a[:, 2:4].copy(), np.column_stack([a[:, 0:2], np.zeros(len(a))])
