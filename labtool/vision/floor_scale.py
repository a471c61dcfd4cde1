"""How well a floor calibration knows metres: the one error of the camera that no driving averages away.

Every position the tracker reports is the camera's ray cut with the marker's plane, so distances on
that plane scale with the camera centre's height above it, H = z_c - h_marker. The floor step fixes
z_c from a board of known square size: a square printed 0.1 % large puts the whole reconstruction,
z_c with it, 0.1 % high, while the marker height is measured apart (a calliper), so distances come
out larger by eps * z_c / H. The pose fit's own noise adds sigma_z / H. Both are common to every
pose of every session recorded with this calibration: wheel radii and wheelbase all scale with it
(the heading ratios do not), so an estimate's covariance gains s^2 p p^T (labtool/estimation/
calibration_scale.py), the part of the error that long sessions are left with.

A printed board is rarely better than 0.1 % to scale, so that is assumed unless the square was
measured (`camera floor --square-std`, docs/camera.md); surveyed floor points (`--points`) carry
only the pose fit's term, their survey being the user's to state.
"""

from __future__ import annotations

import math

from labtool.vision.camera_model import CameraModel

UNMEASURED_PRINT = 0.001  # a printed square's relative error when nobody measured it (docs/camera.md)


def floor_scale_std(
    camera_height: float,
    marker_height: float | None,
    height_std: float,
    *,
    square: float | None = None,
    square_std: float | None = None,
) -> float:
    """The relative standard deviation of the marker plane's metric scale.

    `camera_height` and `height_std` are the camera centre's height above the floor and its standard
    deviation from the pose fit (metres); `square` the floor board's square (None for surveyed
    points) and `square_std` how well it was measured (None: a print's usual UNMEASURED_PRINT).
    """
    above = camera_height - (marker_height or 0.0)
    if not (math.isfinite(above) and above > 0):
        return math.nan
    print_error = 0.0
    if square is not None:
        relative = UNMEASURED_PRINT if square_std is None else square_std / square
        print_error = relative * camera_height
    return math.hypot(print_error, height_std) / above


def board_floor_scale(
    camera: CameraModel, height_std: float, square: float | None, square_std: float | None
) -> float:
    """`floor_scale_std` of a floor step's camera: what `camera floor` and the app's floor step record."""
    height = float(camera.camera_centre()[2])
    return floor_scale_std(height, camera.marker_height, height_std, square=square, square_std=square_std)
