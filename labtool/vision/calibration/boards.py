"""Calibration boards (checkerboard, ChArUco) and finding them in images.

Every calibration step starts from board views: the corners found, subpixel, in a fixed order.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from drivers.camera import IMAGE_SUFFIXES
from labtool.errors import BadInput
from labtool.files.reading import read_bytes

MAX_CORNERS = 100  # inner corners along one side of a printed board, generously
MAX_IMAGE_BYTES = 256 << 20  # a camera frame, even an uncompressed 8K one, is far smaller


class BoardNotFound(BadInput):
    """No calibration board of the given size was found in an image."""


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
