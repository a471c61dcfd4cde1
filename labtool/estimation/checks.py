"""Wiring and unit checks that must stop a fit rather than be fitted (trap 4 of the notes).

The unconstrained 4-parameter fit assumes no signs, so its signs tell what is
wrong. For a correctly wired robot seen by a right-handed camera, c11 = rR/2
and c12 = rL/2 are positive (both wheels forward moves the robot forward) and
c21 = alpha_R > 0 > c22 = alpha_L (the right wheel turns it counter-clockwise).
Each way the wiring can be wrong flips a recognisable set of signs:

    swapped left/right columns (or a mirrored camera frame): c21 < 0 < c22, c11, c12 > 0
    both encoders counting backwards:                         c21 < 0 < c22, c11, c12 < 0
    one encoder counting backwards:                           c21, c22 of one sign, c11, c12 of opposite signs
    marker mounted back to front:                             c21 > 0 > c22, c11, c12 < 0

Only signs that are significant (|c| > 4 std) are read. Headings that do not
follow the encoders at all (radians logged as degrees, a marker seen from
another robot) are caught by the track builder and reported here.
"""

from __future__ import annotations

import numpy as np

from labtool.estimation.result import FourParamEstimate
from labtool.estimation.tracks import TrackSet
from labtool.kinematics.params import Params

SIGNIFICANT = 4.0
PLAUSIBLE = 0.3  # an estimate this far (relative) from nominal is worth a warning about units


def wiring_problem(four: FourParamEstimate) -> tuple[str, str] | None:
    """(check name, sentence for the operator) when the signs of C show a wiring fault, else None."""
    c = four.c.ravel()
    std = np.sqrt(np.clip(np.diag(four.cov), 0.0, None))
    sig = np.abs(c) > SIGNIFICANT * np.maximum(std, 1e-300)
    sign = np.sign(c)
    c11, c12, c21, c22 = sign
    if not sig.all():
        return None
    if c21 > 0 > c22 and c11 > 0 and c12 > 0:
        return None
    if c21 < 0 < c22 and c11 > 0 and c12 > 0:
        return (
            "swapped_wheels",
            "The right wheel turns the robot clockwise, as the left one should: the left and right encoder "
            "columns look swapped (or the camera frame is mirrored, its heading increasing clockwise); swap "
            "the columns in the driver or fix the camera's floor frame, then record again.",
        )
    if c21 < 0 < c22 and c11 < 0 and c12 < 0:
        return (
            "reversed_encoders",
            "The encoders count backwards while the camera sees the robot move forward: both encoder signs "
            "are reversed; negate the counts in the driver (or check the motor wiring), then record again.",
        )
    if c21 * c22 > 0 and c11 * c12 < 0:
        wheel = "right" if c11 < 0 else "left"
        return (
            f"reversed_{wheel}_encoder",
            f"The {wheel} encoder counts backwards (its wheel moves the robot backwards and turns it the "
            f"wrong way): negate the {wheel} counts in the driver, then record again.",
        )
    if c21 > 0 > c22 and c11 < 0 and c12 < 0:
        return (
            "marker_reversed",
            "The robot moves backwards relative to the camera's heading: the marker's front and back LEDs "
            "are swapped (or both encoders count backwards and the columns are swapped); fix the marker or "
            "the tracker's LED colours, then record again.",
        )
    return (
        "inconsistent_signs",
        f"The fitted wheel coefficients have signs ({', '.join('+' if s > 0 else '-' for s in sign)}) "
        "that no wiring explains: check the encoder columns and signs and the camera frame.",
    )


def heading_problem(trackset: TrackSet) -> str | None:
    """A sentence when the camera headings do not follow the encoders at all."""
    flips = trackset.stats.get("heading_flips", 0)
    total = trackset.stats.get("poses_ok", 0)
    if total and flips > 0.2 * total:
        return (
            f"{int(flips)} of {int(total)} camera headings jump by more than 90 degrees against the turning "
            "the encoders show: check that poses.csv theta is in radians and that the marker's front and "
            "back are not swapped."
        )
    return None


def plausibility(params: Params, nominal: Params, method: str) -> str | None:
    rel = params.as_array() / nominal.as_array() - 1.0
    worst = int(np.argmax(np.abs(rel)))
    if abs(rel[worst]) > PLAUSIBLE:
        name = ("r_right", "r_left", "wheelbase")[worst]
        return (
            f"{method}: {name} is {rel[worst] * 100:+.0f} % from nominal; check the units (metres, radians), "
            "ticks_per_rev and the camera scale before trusting it"
        )
    return None
