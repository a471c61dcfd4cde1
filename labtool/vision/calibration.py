"""Camera calibration: intrinsics from board views, floor extrinsics, and the paper's one-view fit.

The recommended recipe (docs/background/vision.md) is two steps: intrinsics from 10-20
tilted board views, then the floor pose from a board lying on the floor (or
surveyed floor points) with the intrinsics held fixed. The paper instead fits
all 11 parameters from one floor view; that maps the floor itself well but
cannot separate focal length from camera height, which matters as soon as the
marker is above the floor, so it is offered for fidelity and warns.

Every result carries the numbers an operator needs to judge it: RMS
reprojection error, per-view RMS (outlier views are dropped with a message),
standard deviations, image coverage, and the floor error measured on points
held out of the fit, in millimetres.
"""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from drivers.camera import IMAGE_SUFFIXES
from labtool.errors import BadInput
from labtool.files.reading import read_bytes, read_text
from labtool.vision.camera_model import CameraModel, PaperCamera

MIN_VIEWS = 3
MAX_CORNERS = 100  # inner corners along one side of a printed board, generously
MAX_IMAGE_BYTES = 256 << 20  # a camera frame, even an uncompressed 8K one, is far smaller
MAX_POINTS_BYTES = 16 << 20  # a CSV of surveyed floor points
GOOD_RMS_PX = 0.2
BAD_RMS_PX = 1.0
_CALIB_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
_INTRINSIC_NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")


class BoardNotFound(BadInput):
    """No calibration board of the given size was found in an image."""


# ------------------------------------------------------------------------------ boards


@dataclass(frozen=True)
class Chessboard:
    """A checkerboard with cols x rows *inner* corners (OpenCV's count), squares in metres."""

    cols: int
    rows: int
    square: float

    def describe(self) -> str:
        return f"{self.cols}x{self.rows} checkerboard"


@dataclass(frozen=True)
class CharucoBoard:
    """A ChArUco board with cols x rows inner corners ((cols+1) x (rows+1) squares)."""

    cols: int
    rows: int
    square: float
    marker: float
    dictionary: str = "DICT_4X4_50"

    def describe(self) -> str:
        return f"{self.cols}x{self.rows} ChArUco board ({self.dictionary})"

    def opencv_board(self) -> cv2.aruco.CharucoBoard:
        _require_charuco_opencv()
        name = self.dictionary.upper()
        if not name.startswith("DICT_"):
            name = "DICT_" + name
        if not hasattr(cv2.aruco, name):
            raise BadInput(f"unknown ArUco dictionary {self.dictionary!r} (e.g. DICT_4X4_50).")
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))
        return cv2.aruco.CharucoBoard(
            (self.cols + 1, self.rows + 1), self.square, self.marker, dictionary
        )


Board = Chessboard | CharucoBoard


@dataclass
class BoardView:
    """Corners found in one image, with their board coordinates.

    The board frame is right-handed with z towards the camera; for a
    checkerboard its origin is the inner corner whose diagonal outer square is
    dark, x runs along the COLS direction (see docs/camera.md).
    """

    name: str
    image_size: tuple[int, int]
    image_points: np.ndarray
    object_points: np.ndarray
    ambiguous_origin: bool = False


def parse_board_size(text: str, what: str = "--board") -> tuple[int, int]:
    """'9x6' -> (9, 6): inner corners, as OpenCV counts them. `what` names the field in the message."""
    parts = text.lower().replace("×", "x").split("x")
    try:
        cols, rows = (int(p) for p in parts)
    except ValueError:
        raise BadInput(f"{what} {text!r}: give the inner corners as COLSxROWS, e.g. 9x6.") from None
    if cols < 2 or rows < 2:
        raise BadInput(f"{what} {text!r}: a board needs at least 2x2 inner corners.")
    if cols > MAX_CORNERS or rows > MAX_CORNERS:
        raise BadInput(f"{what} {text!r}: at most {MAX_CORNERS} inner corners a side; count them again.")
    return cols, rows


def read_image(path: str | os.PathLike[str]) -> np.ndarray:
    """An image file as 8-bit grey; one sentence naming the file when it is not one.

    The file is opened as a regular file without blocking (a FIFO, a device or a folder named
    like an image is refused, never waited on) and read up to `MAX_IMAGE_BYTES`.
    """
    p = Path(path)
    raw = read_bytes(p, limit=MAX_IMAGE_BYTES, what="image")
    data = np.frombuffer(raw, dtype=np.uint8)
    image = cv2.imdecode(data, cv2.IMREAD_GRAYSCALE) if data.size else None
    if image is None:
        raise BadInput(f"{p}: not an image OpenCV can decode (PNG, JPEG, BMP, TIFF, PPM/PGM).")
    return image


def image_files(paths: Sequence[str | os.PathLike[str]]) -> list[Path]:
    """The images named: files as given, folders replaced by the images in them (sorted).

    A folder without images, a name that does not exist or a folder that cannot be listed is
    one sentence; whether each file really is an image is `read_image`'s to say.
    """
    out: list[Path] = []
    for given in paths:
        p = Path(given)
        if not p.is_dir():
            if not os.path.lexists(p):
                raise BadInput(f"{p}: no such image or folder.")
            out.append(p)
            continue
        try:
            found = sorted(q for q in p.iterdir() if q.suffix.lower() in IMAGE_SUFFIXES)
        except OSError as exc:
            raise BadInput(f"{p}: the folder cannot be listed ({exc.strerror or exc}).") from None
        if not found:
            raise BadInput(f"{p}: no images in this folder (looked for {', '.join(IMAGE_SUFFIXES)}).")
        out.extend(found)
    return out


def detect_board(image: np.ndarray, board: Board, name: str) -> BoardView:
    """Find the board's corners in one image (grey or BGR)."""
    grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    size = (grey.shape[1], grey.shape[0])
    if isinstance(board, Chessboard):
        return _detect_chessboard(grey, board, name, size)
    return _detect_charuco(grey, board, name, size)


def _detect_chessboard(
    grey: np.ndarray, board: Chessboard, name: str, size: tuple[int, int]
) -> BoardView:
    pattern = (board.cols, board.rows)
    # CALIB_CB_NORMALIZE_IMAGE costs accuracy (0.2 px instead of 0.06 px on renders): leave it out;
    # the exhaustive search is tried only when the quick one fails.
    found, corners = cv2.findChessboardCornersSB(grey, pattern, flags=cv2.CALIB_CB_ACCURACY)
    if not found:
        flags = cv2.CALIB_CB_ACCURACY | cv2.CALIB_CB_EXHAUSTIVE
        found, corners = cv2.findChessboardCornersSB(grey, pattern, flags=flags)
    if not found or corners is None:
        raise BoardNotFound(
            f"no {board.describe()} found in {name}: check that --board counts the inner "
            "corners (COLSxROWS) and that the whole board is in view and sharp."
        )
    grid = np.asarray(corners, dtype=np.float64).reshape(board.rows, board.cols, 2)
    if _touches_more_squares(grey, grid):
        raise BoardNotFound(
            f"the board in {name} has more squares than a {board.describe()}: "
            "--board must count all inner corners (COLSxROWS)."
        )
    grid, ambiguous = _canonical_order(grey, grid)
    j, i = np.mgrid[0 : board.rows, 0 : board.cols]
    obj = np.stack([i.ravel() * board.square, j.ravel() * board.square, np.zeros(i.size)], axis=1)
    return BoardView(name, size, grid.reshape(-1, 2), obj, ambiguous)


def _sample(grey: np.ndarray, p: np.ndarray, radius: int = 1) -> float | None:
    u, v = round(p[0]), round(p[1])
    h, w = grey.shape
    if u - radius < 0 or v - radius < 0 or u + radius >= w or v + radius >= h:
        return None
    return float(grey[v - radius : v + radius + 1, u - radius : u + radius + 1].mean())


def _touches_more_squares(grey: np.ndarray, grid: np.ndarray) -> bool:
    """True when the checker pattern continues beyond the detected corners (--board too small).

    Beyond each outermost row or column of inner corners lies one row of edge
    squares and then the board's margin. A quarter square past the edge
    squares, two points half a square apart along the edge both fall on the
    margin (or whatever is beyond it) on a board of the right size, but on a
    dark and a light square on a side where the board is larger.
    """
    rows, cols = grid.shape[:2]

    def probe(corner: np.ndarray, inward: np.ndarray, prev: np.ndarray, nxt: np.ndarray) -> float | None:
        out = corner - inward
        along = (nxt - prev) / 4
        a = _sample(grey, corner + 1.25 * out + along)
        b = _sample(grey, corner + 1.25 * out - along)
        return None if a is None or b is None else abs(a - b)

    sides: list[list[float | None]] = [
        [probe(grid[r, 0], grid[r, 1], grid[r - 1, 0], grid[r + 1, 0]) for r in range(1, rows - 1)],
        [probe(grid[r, -1], grid[r, -2], grid[r - 1, -1], grid[r + 1, -1]) for r in range(1, rows - 1)],
        [probe(grid[0, c], grid[1, c], grid[0, c - 1], grid[0, c + 1]) for c in range(1, cols - 1)],
        [probe(grid[-1, c], grid[-2, c], grid[-1, c - 1], grid[-1, c + 1]) for c in range(1, cols - 1)],
    ]
    inner: list[float] = []
    for r in range(rows - 1):
        for c in range(cols - 2):
            a = _sample(grey, (grid[r, c] + grid[r + 1, c + 1]) / 2)
            b = _sample(grey, (grid[r, c + 1] + grid[r + 1, c + 2]) / 2)
            if a is not None and b is not None:
                inner.append(abs(a - b))
    if not inner:
        return False
    square_contrast = float(np.median(inner))
    for side in sides:
        seen = [x for x in side if x is not None]
        if seen and float(np.median(seen)) > 0.5 * square_contrast:
            return True
    return False


def _canonical_order(grey: np.ndarray, grid: np.ndarray) -> tuple[np.ndarray, bool]:
    """Reorder the corner grid so that the board frame does not depend on OpenCV's choice.

    First chirality: z towards the camera means the rows and columns turn
    clockwise in the image (v points down). Then, of the two orders left, the
    origin is the corner whose diagonal outer square is dark; when cols + rows
    is even both are dark and the origin is the one nearer the image's top-left.
    """
    di = grid[0, 1] - grid[0, 0]
    dj = grid[1, 0] - grid[0, 0]
    if di[0] * dj[1] - di[1] * dj[0] > 0:
        grid = grid[::-1, :]
    rows, cols = grid.shape[:2]
    if (rows + cols) % 2 == 1:
        first = grid[0, 0] - 0.5 * ((grid[0, 1] - grid[0, 0]) + (grid[1, 0] - grid[0, 0]))
        last = grid[-1, -1] + 0.5 * ((grid[-1, -1] - grid[-1, -2]) + (grid[-1, -1] - grid[-2, -1]))
        a, b = _sample(grey, first), _sample(grey, last)
        if a is not None and b is not None:
            if a > b:
                grid = grid[::-1, ::-1]
            return grid, False
    if grid[0, 0].sum() > grid[-1, -1].sum():
        grid = grid[::-1, ::-1]
    return grid, True


def _require_charuco_opencv() -> None:
    major, minor = (int(x) for x in cv2.__version__.split(".")[:2])
    if (major, minor) < (4, 14):
        raise BadInput(
            f"ChArUco boards need OpenCV 4.14 or newer (this is {cv2.__version__}, whose ChArUco "
            "corners are biased by half a pixel): upgrade opencv-python-headless or use a checkerboard."
        )


def _detect_charuco(
    grey: np.ndarray, board: CharucoBoard, name: str, size: tuple[int, int]
) -> BoardView:
    cv_board = board.opencv_board()
    detector = cv2.aruco.CharucoDetector(cv_board)
    corners, ids, _, _ = detector.detectBoard(grey)
    if corners is None or ids is None or len(np.asarray(ids).ravel()) < 6:
        raise BoardNotFound(
            f"no {board.describe()} found in {name} (fewer than 6 corners): check --board, "
            "--charuco and that the markers are in view and sharp."
        )
    ids = np.asarray(ids).ravel().astype(int)
    pts = np.asarray(corners, dtype=np.float64).reshape(-1, 2)
    if cv_board.checkCharucoCornersCollinear(ids.reshape(-1, 1)):
        raise BoardNotFound(f"the ChArUco corners found in {name} lie on one line: show more of the board.")
    xy = np.asarray(cv_board.getChessboardCorners(), dtype=np.float64)[ids, :2]
    # OpenCV's board frame has y down the printed board and z into it; flip y for z out of it.
    obj = np.column_stack([xy[:, 0] - board.square, board.square - xy[:, 1], np.zeros(len(ids))])
    return BoardView(name, size, pts, obj)


def detect_views(
    paths: Sequence[str | os.PathLike[str]],
    board: Board,
    *,
    progress: Callable[[str], None] | None = None,
) -> tuple[list[BoardView], list[str]]:
    """Board views from image files, and one message per image in which no board was found.

    Unreadable files and images of a different size are errors; an image
    without a board is only skipped, since a calibration set often has a few.
    """
    views: list[BoardView] = []
    skipped: list[str] = []
    size: tuple[int, int] | None = None
    first = ""
    for path in paths:
        name = str(path)
        image = read_image(path)
        this = (image.shape[1], image.shape[0])
        if size is None:
            size, first = this, name
        elif this != size:
            raise BadInput(
                f"image {name} is {this[0]}x{this[1]} but {first} is {size[0]}x{size[1]}: "
                "all calibration images must come from the same camera mode."
            )
        try:
            view = detect_board(image, board, name)
        except BoardNotFound as exc:
            skipped.append(str(exc))
            if progress:
                progress(f"{name}: no board found")
            continue
        views.append(view)
        if progress:
            progress(f"{name}: {len(view.image_points)} corners")
    return views, skipped


# ------------------------------------------------------------------------------ intrinsics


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


# ------------------------------------------------------------------------------ floor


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


# ------------------------------------------------------------------------------ the paper's fit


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
