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

Only signs that are significant (|c| > 4 std) are read, and only on data the
screen has cleaned: a wild frame or an encoder glitch is named as such
(`screening_problem`, `encoder_problem`, `glitch_warning`), never as wiring.
Headings that do not follow the encoders at all (radians logged as degrees, a
marker seen from another robot) are caught by the screen and reported here.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from labtool.estimation.preparation.encoders import Glitch
from labtool.estimation.result import FourParamEstimate
from labtool.estimation.tracks import TrackSet
from labtool.kinematics.params import Params

SIGNIFICANT = 4.0
PLAUSIBLE = 0.3  # an estimate this far (relative) from nominal is worth a warning about units
TOO_MANY_WILD = 0.2  # share of camera frames with wild headings or positions beyond which nothing is fitted
TOO_MANY_FLIPS = 0.45  # share of flipped headings whose branch no check confirmed: a coin toss
TOO_MANY_FLIP_RUNS = 0.2  # flip runs per camera frame beyond which the tracker's front and back mean nothing
TOO_MANY_GLITCHES = 0.01  # share of encoder readings that may be glitches ...
MAX_GLITCHES = 5  # ... or this many, whichever is more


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


def screening_problem(trackset: TrackSet) -> str | None:
    """A sentence when the camera data are too spoilt to repair, naming the real cause; else None.

    The screen (`labtool.estimation.preparation`) corrects the odd flipped heading
    and drops the odd wild frame; beyond these shares the data cannot be told
    apart from the fault, and fitting them would give confident nonsense.
    Flips are judged by what makes them untrustworthy, not by their number: one
    long flipped stretch whose branch the positions confirm is corrected
    whatever its length, while a tracker that swaps the LEDs every few frames
    (many runs), or flips that only a thin majority of frames oriented, are
    refused.
    """
    s = trackset.stats
    total = int(s.get("poses_ok", 0))
    if not total:
        return None
    wild = int(s.get("wild_headings", 0))
    flips = int(s.get("heading_flips_corrected", 0) + s.get("heading_flips_dropped", 0))
    runs = int(s.get("heading_flip_runs", 0))
    unconfirmed = int(s.get("heading_flips_unconfirmed", 0))
    outliers = int(s.get("outlier_poses_dropped", 0))
    if wild > TOO_MANY_WILD * total:
        return (
            f"{wild} of {total} camera headings follow neither the turning the encoders show nor its "
            "opposite: check that poses.csv theta is in radians and that the encoders belong to this robot."
        )
    if runs > TOO_MANY_FLIP_RUNS * total:
        return (
            f"{flips} of {total} camera headings are 180 degrees off, in {runs} separate runs: the tracker "
            "swaps the marker's front and back LEDs so often that which is which means nothing; fix its "
            "LED colours or thresholds, then record again."
        )
    if unconfirmed > TOO_MANY_FLIPS * total:
        return (
            f"{unconfirmed} of {total} camera headings are 180 degrees off and neither the positions nor "
            "the frames around tell which way the marker points: front and back are a coin toss; fix the "
            "tracker's LED colours or thresholds, then record again."
        )
    if outliers > TOO_MANY_WILD * total:
        return (
            f"{outliers} of {total} camera poses are far from where the encoders put the robot: too many "
            "wild frames (reflections, another marker, a tracker that loses the LEDs) to tell the robot's "
            "track; fix the tracking (lighting, thresholds, the arena), then record again."
        )
    return None


def encoder_problem(glitches: Sequence[Glitch], readings: int) -> str | None:
    """A sentence when the encoder counts jump too often to be trusted (an encoder or link fault)."""
    if len(glitches) > max(MAX_GLITCHES, TOO_MANY_GLITCHES * readings):
        return (
            f"{len(glitches)} of {readings} encoder readings jump by more than the wheels can turn: the "
            "encoder or its link is faulty (garbled replies, a counter that skips); check the cable, the "
            "baud rate and the driver, then record again."
        )
    return None


def glitch_warning(glitches: Sequence[Glitch]) -> str | None:
    if not glitches:
        return None
    worst = max(glitches, key=lambda g: abs(g.ticks))
    return (
        f"{len(glitches)} encoder reading(s) changed faster than the wheels can turn (worst: "
        f"{worst.describe()}): encoder glitches (a garbled reply, a counter that skips), left out of "
        "every fit; not a camera gap and not the wiring"
    )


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
