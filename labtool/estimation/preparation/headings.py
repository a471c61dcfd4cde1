"""Stage 5 of the preparation: headings unwrapped with the encoders, and the tracks they make.

The tracker's heading minus the turning the nominal parameters predict changes
slowly (by the few percent the nominal values are off), so unwrapping that
difference and adding the prediction back is right even across a camera gap
that hid more than pi of turning, where a plain ``np.unwrap`` silently loses a
turn. Where a gap hid so much turning that even this is in doubt, the stretch
is split there: each side becomes a track of its own, with its own start pose.
"""

from __future__ import annotations

import math

import numpy as np

from labtool.estimation.preparation.poses import ScreenedPoses
from labtool.estimation.stats import wrap_angle
from labtool.estimation.tracks import MIN_TRACK_POSES, Track
from labtool.kinematics.params import Params

# The nominal parameters are assumed within this fraction of the truth when unwrapping across gaps.
NOMINAL_TOLERANCE = 0.1


def unwrap_runs(
    screened: ScreenedPoses, nominal: Params, stats: dict[str, float]
) -> tuple[list[Track], list[str]]:
    """The kept samples of each screened stretch, unwrapped into tracks; the warnings of doubtful gaps."""
    tracks: list[Track] = []
    warnings: list[str] = []
    for run, v in zip(screened.runs, screened.verdicts, strict=True):
        c = run.cam
        idx = np.flatnonzero(v.keep)
        t, raw, pr, pl = c.t[idx], v.theta[idx], c.phi_r[idx], c.phi_l[idx]
        stats["headings_wrapped"] += int(np.count_nonzero(np.abs(np.diff(raw)) > math.pi))
        for piece in _pieces(t, pr, pl, nominal, stats, warnings):
            if piece.sum() < MIN_TRACK_POSES:
                continue
            sel = idx[piece]
            theta = guided_unwrap(raw[piece], pr[piece], pl[piece], nominal)
            tracks.append(
                Track(
                    run.phase,
                    run.enc_t,
                    run.enc_r,
                    run.enc_l,
                    c.t[sel],
                    c.x[sel],
                    c.y[sel],
                    theta,
                    c.phi_r[sel],
                    c.phi_l[sel],
                )
            )
    return tracks, warnings


def _nominal_turn(pr: np.ndarray, pl: np.ndarray, nominal: Params) -> np.ndarray:
    return nominal.alpha_right * pr + nominal.alpha_left * pl


def guided_unwrap(raw: np.ndarray, pr: np.ndarray, pl: np.ndarray, nominal: Params) -> np.ndarray:
    """Headings unwrapped with the turning the nominal parameters predict from the wheel angles."""
    pred = _nominal_turn(pr, pl, nominal)
    q = np.unwrap(wrap_angle(raw - pred))
    return q + pred


def _pieces(
    t: np.ndarray,
    pr: np.ndarray,
    pl: np.ndarray,
    nominal: Params,
    stats: dict[str, float],
    warnings: list[str],
) -> list[np.ndarray]:
    """Boolean masks of the pieces that can be unwrapped with the encoders; doubtful gaps split."""
    n = t.size
    if n == 0:
        return []
    pred = _nominal_turn(pr, pl, nominal)
    masks: list[np.ndarray] = []
    turn = np.abs(np.diff(pred))
    hidden = turn > math.pi
    doubtful = turn * NOMINAL_TOLERANCE > 0.5 * math.pi
    if hidden.any():
        stats["hidden_turns"] += int(hidden.sum())
        worst = int(np.argmax(turn))
        lost = t[worst + 1] - t[worst]
        warnings.append(
            f"the camera lost the robot for {lost:.1f} s at t = {t[worst]:.1f} s while it turned about "
            f"{math.degrees(turn[worst]):.0f} degrees; the heading was unwrapped with the encoders"
        )
    cuts = np.flatnonzero(doubtful) + 1
    stats["heading_splits"] += int(cuts.size)
    for piece in np.split(np.arange(n), cuts):
        mask = np.zeros(n, dtype=bool)
        mask[piece] = True
        masks.append(mask)
    if cuts.size:
        warnings.append(
            f"{cuts.size} camera gap(s) hid too much turning to unwrap the heading safely; the data on "
            "either side were fitted as separate stretches"
        )
    return masks
