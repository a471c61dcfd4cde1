"""Intrinsics from 10-20 tilted board views.

With the numbers to judge them by: RMS, per-view RMS (outliers dropped), standard deviations, coverage.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from labtool.errors import BadInput
from labtool.vision.calibration.boards import BoardView
from labtool.vision.camera_model import CameraModel

MIN_VIEWS = 3
GOOD_RMS_PX = 0.2
BAD_RMS_PX = 1.0
_CALIB_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
_INTRINSIC_NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")


@dataclass
class IntrinsicCalibration:
    camera: CameraModel
    rms_px: float
    view_rms: dict[str, float]
    dropped: list[str]
    std: dict[str, float]
    coverage: float
    sparse_regions: list[str]
    fixed: tuple[str, ...]

    def report(self) -> str:
        K, d = self.camera.K, self.camera.dist
        n_used = len(self.view_rms)
        lines = [
            f"intrinsic calibration, {self.camera.model} model: "
            f"{n_used} view{'s' if n_used != 1 else ''} used, {len(self.dropped)} dropped",
        ]
        lines += [f"  {m}" for m in self.dropped]
        lines.append(f"RMS reprojection error: {self.rms_px:.3f} px ({_judge_rms(self.rms_px)})")
        values = {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2]}
        values.update(dict(zip(("k1", "k2", "p1", "p2", "k3"), d[:5], strict=False)))
        for name in _INTRINSIC_NAMES:
            if name not in values:
                continue
            if name in self.fixed:
                if name in ("cx", "cy"):
                    lines.append(f"  {name} = {values[name]:.2f} (fixed)")
                continue
            unit, fmt = (" px", ".2f") if name in ("fx", "fy", "cx", "cy") else ("", ".5f")
            lines.append(f"  {name} = {values[name]:{fmt}} ± {self.std.get(name, 0.0):{fmt}}{unit}")
        worst = max(self.view_rms.items(), key=lambda kv: kv[1])
        lines.append(f"worst view: {worst[0]} at {worst[1]:.3f} px")
        cover = f"coverage: {100 * self.coverage:.0f} % of the image"
        if self.sparse_regions:
            cover += "; add views covering the " + ", ".join(self.sparse_regions)
        lines.append(cover)
        return "\n".join(lines)


def _judge_rms(rms: float) -> str:
    if rms < GOOD_RMS_PX:
        return "good"
    if rms <= 0.5:
        return "typical of a webcam"
    if rms <= BAD_RMS_PX:
        return "poor: check focus, motion blur and board flatness"
    return "something is wrong: check the board size and the images"


def calibrate_intrinsics(
    views: Sequence[BoardView],
    model: str = "full",
    *,
    outlier_ratio: float = 3.0,
    outlier_floor_px: float = 0.25,
    min_views: int = MIN_VIEWS,
    skipped: Sequence[str] = (),
) -> IntrinsicCalibration:
    """Intrinsics (K, dist) from board views.

    model 'paper': k1 only, principal point fixed at the image centre ((W-1)/2,
    (H-1)/2 with OpenCV's pixel centres). model 'full': OpenCV's k1, k2, p1, p2
    and the principal point (k3 stays 0: with 10-20 views it mostly fits noise).
    Views whose RMS exceeds max(outlier_ratio x median, outlier_floor_px) are
    dropped once, with a message, and the rest recalibrated.
    """
    if model not in ("paper", "full"):
        raise BadInput(f"--model {model!r}: choose 'paper' or 'full'.")
    views = list(views)
    if len(views) < min_views:
        found = ", ".join(v.name for v in views) or "none"
        why = ("; " + "; ".join(skipped)) if skipped else ""
        raise BadInput(
            f"need at least {min_views} images with the board found, got {len(views)} "
            f"({found}){why}. Take 10-20 tilted views covering the whole image."
        )
    size = views[0].image_size
    result = _calibrate(views, size, model)
    rms, K, dist, std, per_view = result
    dropped: list[str] = []
    median = float(np.median(per_view))
    limit = max(outlier_ratio * median, outlier_floor_px)
    keep = [v for v, e in zip(views, per_view, strict=True) if e <= limit]
    if len(keep) < len(views) and len(keep) >= min_views:
        for v, e in zip(views, per_view, strict=True):
            if e > limit:
                dropped.append(
                    f"dropped {v.name}: RMS {e:.2f} px against a median of {median:.2f} px "
                    "(motion blur, a bent board or a misdetection?)"
                )
        views = keep
        rms, K, dist, std, per_view = _calibrate(views, size, model)
    fixed = ("cx", "cy", "k2", "p1", "p2", "k3") if model == "paper" else ("k3",)
    camera = CameraModel(image_size=size, K=K, dist=dist, model=model, rms_px=rms)
    coverage, sparse = image_coverage(views, size)
    return IntrinsicCalibration(
        camera=camera,
        rms_px=rms,
        view_rms={v.name: float(e) for v, e in zip(views, per_view, strict=True)},
        dropped=dropped,
        std=std,
        coverage=coverage,
        sparse_regions=sparse,
        fixed=fixed,
    )


def _calibrate(
    views: Sequence[BoardView], size: tuple[int, int], model: str
) -> tuple[float, np.ndarray, np.ndarray, dict[str, float], np.ndarray]:
    obj = [v.object_points.astype(np.float32) for v in views]
    img = [v.image_points.astype(np.float32).reshape(-1, 1, 2) for v in views]
    w, h = size
    if model == "paper":
        K0 = cv2.initCameraMatrix2D(obj, img, size, 1.0)
        K0[0, 2], K0[1, 2] = (w - 1) / 2, (h - 1) / 2
        flags = (
            cv2.CALIB_USE_INTRINSIC_GUESS
            | cv2.CALIB_FIX_PRINCIPAL_POINT
            | cv2.CALIB_ZERO_TANGENT_DIST
            | cv2.CALIB_FIX_K2
            | cv2.CALIB_FIX_K3
        )
    else:
        K0 = np.eye(3)
        flags = cv2.CALIB_FIX_K3
    try:
        out = cv2.calibrateCameraExtended(
            obj, img, size, K0, np.zeros(5), flags=flags, criteria=_CALIB_CRITERIA
        )
    except cv2.error as exc:
        raise BadInput(
            f"the calibration did not converge ({exc.err.strip() if hasattr(exc, 'err') else exc}): "
            "use more views with the board tilted in different directions."
        ) from exc
    rms, K, dist = out[0], out[1], np.asarray(out[2], dtype=np.float64).ravel()
    std_intr = np.asarray(out[5], dtype=np.float64).ravel()
    per_view = np.asarray(out[7], dtype=np.float64).ravel()
    d5 = np.zeros(5)
    d5[: min(5, dist.size)] = dist[:5]
    if model == "paper":
        d5[1:] = 0.0
    std = {n: float(std_intr[i]) for i, n in enumerate(_INTRINSIC_NAMES) if i < std_intr.size}
    return float(rms), np.asarray(K, dtype=np.float64), d5, std, per_view


def image_coverage(
    views: Sequence[BoardView], size: tuple[int, int], cells: int = 3
) -> tuple[float, list[str]]:
    """Fraction of the image covered by the views' board outlines, and the sparse regions."""
    w, h = size
    scale = 8
    mask = np.zeros((max(1, h // scale), max(1, w // scale)), dtype=np.uint8)
    for v in views:
        hull = cv2.convexHull((v.image_points / scale).astype(np.int32).reshape(-1, 1, 2))
        cv2.fillConvexPoly(mask, hull, 1)
    names = {
        (0, 0): "top-left", (0, 1): "top", (0, 2): "top-right",
        (1, 0): "left", (1, 1): "centre", (1, 2): "right",
        (2, 0): "bottom-left", (2, 1): "bottom", (2, 2): "bottom-right",
    }
    sparse = []
    mh, mw = mask.shape
    for r in range(cells):
        for c in range(cells):
            cell = mask[r * mh // cells : (r + 1) * mh // cells, c * mw // cells : (c + 1) * mw // cells]
            if cell.size and cell.mean() < 0.25 and (r, c) in names:
                sparse.append(names[(r, c)])
    return float(mask.mean()), sparse
