"""The paper's one-view fit of all 11 parameters.

It maps the floor itself well but cannot separate focal length from camera height.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from labtool.errors import BadInput
from labtool.vision.calibration.floor import _as_points3, _held_out_error, solve_floor_pose
from labtool.vision.camera_model import CameraModel, PaperCamera


@dataclass
class PaperFit:
    camera: CameraModel
    params: PaperCamera
    std: dict[str, float]
    rms_px: float
    floor_error_m: float | None
    floor_error_max_m: float | None
    correlation_f_height: float
    n_points: int
    source: str
    warning: str

    def report(self) -> str:
        p, s = self.params, self.std
        lines = [f"paper single-view fit (11 parameters) from {self.source} ({self.n_points} points)"]
        lines.append(f"reprojection RMS: {self.rms_px:.3f} px")
        if self.floor_error_m is not None and self.floor_error_max_m is not None:
            lines.append(
                f"floor error on held-out points: {1000 * self.floor_error_m:.2f} mm RMS, "
                f"{1000 * self.floor_error_max_m:.2f} mm max"
            )
        lines.append(f"  k_r = {p.k_r:.5f} ± {s['k_r']:.5f}")
        lines.append(f"  f = ({p.f[0]:.1f} ± {s['fx']:.1f}, {p.f[1]:.1f} ± {s['fy']:.1f}) px")
        lines.append(f"  c = ({p.c[0]:.1f} ± {s['cx']:.1f}, {p.c[1]:.1f} ± {s['cy']:.1f}) px")
        lines.append(
            f"  camera at ({p.position[0]:.4f}, {p.position[1]:.4f}, {p.position[2]:.4f}) m "
            f"± ({s['x']:.4f}, {s['y']:.4f}, {s['z']:.4f})"
        )
        lines.append(
            "  roll, pitch, yaw = "
            f"{math.degrees(p.roll):.2f}°, {math.degrees(p.pitch):.2f}°, {math.degrees(p.yaw):.2f}°"
        )
        lines.append(f"warning: {self.warning}")
        return "\n".join(lines)


def _paper_residuals(
    v: np.ndarray, pixels: np.ndarray, points: np.ndarray, size: tuple[int, int]
) -> np.ndarray:
    cam = CameraModel.from_paper(PaperCamera.from_vector(v), size)
    return (cam.project(points) - pixels).ravel()


def _fit_paper(
    x0: np.ndarray, pixels: np.ndarray, points: np.ndarray, size: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray]:
    from scipy.optimize import least_squares  # imported on use: 0.4 s that other commands need not pay

    res = least_squares(_paper_residuals, x0, args=(pixels, points, size), method="lm", x_scale="jac")
    return res.x, res.jac


def fit_paper_single_view(
    pixels: np.ndarray,
    points: np.ndarray,
    image_size: tuple[int, int],
    *,
    initial: CameraModel | None = None,
    marker_height: float | None = None,
    source: str = "one floor view",
) -> PaperFit:
    """All 11 paper parameters from one view of floor points, by Gauss-Newton (Levenberg-Marquardt).

    `initial` supplies the starting intrinsics (else f = image width, no
    distortion); the starting pose comes from IPPE.
    """
    pixels = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
    points = _as_points3(points)
    if len(points) < 8:
        raise BadInput(f"the 11-parameter fit needs at least 8 floor points, got {len(points)}.")
    w, h = image_size
    if initial is None:
        K = np.array([[float(w), 0, (w - 1) / 2], [0, float(w), (h - 1) / 2], [0, 0, 1]])
        k1 = 0.0
    else:
        K, k1 = initial.K.copy(), float(initial.dist[0])
    start = CameraModel(image_size=image_size, K=K, dist=np.array([k1, 0, 0, 0, 0.0]), model="paper")
    start = start.with_floor(*solve_floor_pose(start, pixels, points))
    x0 = start.to_paper().as_vector()
    x, jac = _fit_paper(x0, pixels, points, image_size)

    def fit(mask: np.ndarray) -> CameraModel:
        xm, _ = _fit_paper(x, pixels[mask], points[mask], image_size)
        return CameraModel.from_paper(PaperCamera.from_vector(xm), image_size)

    params = PaperCamera.from_vector(x)
    rms_err, max_err, _ = _held_out_error(pixels, points, fit)
    residuals = _paper_residuals(x, pixels, points, image_size)
    dof = max(1, residuals.size - x.size)
    s2 = float(residuals @ residuals) / dof
    cov = np.linalg.pinv(jac.T @ jac) * s2
    std_v = np.sqrt(np.clip(np.diag(cov), 0, None))
    std = dict(zip(PaperCamera.NAMES, (float(s) for s in std_v), strict=True))
    i_f, i_z = PaperCamera.NAMES.index("fx"), PaperCamera.NAMES.index("z")
    denom = std_v[i_f] * std_v[i_z]
    corr = float(cov[i_f, i_z] / denom) if denom > 0 else 0.0
    camera = CameraModel.from_paper(
        params, image_size, marker_height=marker_height, floor_error_m=rms_err,
        rms_px=float(np.sqrt(np.mean(residuals.reshape(-1, 2) ** 2) * 2)),
    )
    warning = (
        "one floor view cannot separate focal length from camera height "
        f"(fx = {params.f[0]:.0f} ± {std['fx']:.0f} px, correlation with the height {corr:+.2f}): "
        "it maps the floor itself well, but points above it (the marker) may be off; prefer "
        "'labtool camera calibrate' with board views, then the floor step."
    )
    return PaperFit(
        camera=camera,
        params=params,
        std=std,
        rms_px=float(camera.rms_px or 0.0),
        floor_error_m=rms_err,
        floor_error_max_m=max_err,
        correlation_f_height=corr,
        n_points=len(points),
        source=source,
        warning=warning,
    )
