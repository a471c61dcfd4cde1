"""Camera calibration: intrinsics from board views, floor extrinsics, and the paper's one-view fit.

The recommended recipe (docs/background/vision.md) is two steps: intrinsics from 10-20
tilted board views (`intrinsics`), then the floor pose from a board lying on the floor (or
surveyed floor points) with the intrinsics held fixed (`floor`). The paper instead fits
all 11 parameters from one floor view (`paper_fit`); that maps the floor itself well but
cannot separate focal length from camera height, which matters as soon as the marker
is above the floor, so it is offered for fidelity and warns. `boards` finds the boards.

Every result carries the numbers an operator needs to judge it: RMS
reprojection error, per-view RMS (outlier views are dropped with a message),
standard deviations, image coverage, and the floor error measured on points
held out of the fit, in millimetres.
"""

from labtool.vision.calibration.boards import (
    MAX_CORNERS,
    MAX_IMAGE_BYTES,
    Board,
    BoardNotFound,
    BoardView,
    CharucoBoard,
    Chessboard,
    detect_board,
    detect_views,
    image_files,
    parse_board_size,
    read_image,
)
from labtool.vision.calibration.floor import (
    MAX_POINTS_BYTES,
    FloorCalibration,
    floor_from_points,
    floor_from_view,
    load_floor_points,
    solve_floor_pose,
)
from labtool.vision.calibration.intrinsics import (
    BAD_RMS_PX,
    GOOD_RMS_PX,
    MIN_VIEWS,
    IntrinsicCalibration,
    calibrate_intrinsics,
    image_coverage,
)
from labtool.vision.calibration.paper_fit import PaperFit, fit_paper_single_view

__all__ = [
    "BAD_RMS_PX", "GOOD_RMS_PX", "MAX_CORNERS", "MAX_IMAGE_BYTES", "MAX_POINTS_BYTES", "MIN_VIEWS",
    "Board", "BoardNotFound", "BoardView", "CharucoBoard", "Chessboard", "FloorCalibration",
    "IntrinsicCalibration", "PaperFit", "calibrate_intrinsics", "detect_board", "detect_views",
    "fit_paper_single_view", "floor_from_points", "floor_from_view", "image_coverage", "image_files",
    "load_floor_points", "parse_board_size", "read_image", "solve_floor_pose",
]
