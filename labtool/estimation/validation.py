"""Validation: dead-reckon data the estimate never saw and compare with the camera (the paper's Fig. 10).

The validation phase is dead-reckoned from its first pose with each set of
parameters -- nominal, every method's estimate, parameters the user gives --
and compared with the camera: position-error norm and heading error over
time, summarised as RMS, max, final value and final error per distance
travelled. The start pose is the camera's, averaged over the first two
seconds (aligning the odometry on them), so that one noisy camera frame does
not tilt the whole validation; after that the odometry runs free.

Without a validation phase, `cross_validate` splits the identification data
into time blocks, fits on all but one and validates on that one. Its results
are labelled as cross-validation: they share the session's conditions and are
optimistic next to a separate validation run.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from labtool.errors import SessionError
from labtool.estimation.preparation import prepare
from labtool.estimation.preparation.encoders import DEFAULT_MAX_GAP
from labtool.estimation.tracks import Track, TrackSet, wrap_angle
from labtool.estimation.trajectory import (
    NO_MARKER,
    Grid,
    Marker,
    align_pose0,
    make_grid,
    marker_point,
    to_axle,
)
from labtool.kinematics.odometry import increments, integrate
from labtool.kinematics.params import Params
from labtool.session.data import Phase, SessionData

ALIGN_SECONDS = 2.0
CV_BLOCKS = 4
NOISE_BLOCK = 5.0  # s; the held-out error's noise is estimated from means over blocks this long

# Odometry to validate: physical parameters, or the 2x2 C matrix of the 4-parameter model.
Odometry = Params | np.ndarray


@dataclass
class ValidationResult:
    """Errors of one odometry over a validation stretch, with their time series."""

    t: np.ndarray
    pos_err: np.ndarray
    heading_err: np.ndarray
    distance: float

    def summary(self) -> dict[str, float]:
        p, h = self.pos_err, np.abs(self.heading_err)
        final = float(p[-1]) if p.size else float("nan")
        return {
            "pos_rms": float(np.sqrt(np.mean(p**2))),
            "pos_max": float(np.max(p)),
            "pos_final": final,
            "heading_rms": float(np.sqrt(np.mean(h**2))),
            "heading_max": float(np.max(h)),
            "heading_final": float(h[-1]),
            "distance": self.distance,
            "pos_per_distance": final / self.distance if self.distance > 0 else float("nan"),
        }

    @staticmethod
    def combine(parts: list[ValidationResult]) -> ValidationResult:
        return ValidationResult(
            np.concatenate([p.t for p in parts]),
            np.concatenate([p.pos_err for p in parts]),
            np.concatenate([p.heading_err for p in parts]),
            float(sum(p.distance for p in parts)),
        )


def _increments(model: Odometry, phi_r: np.ndarray, phi_l: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(model, Params):
        return increments(theta_right=phi_r, theta_left=phi_l, params=model)
    c = np.asarray(model, dtype=float)
    d_r, d_l = np.diff(phi_r), np.diff(phi_l)
    return c[0, 0] * d_r + c[0, 1] * d_l, c[1, 0] * d_r + c[1, 1] * d_l


def validate_track(
    track: Track,
    model: Odometry,
    nominal: Params,
    align: float = ALIGN_SECONDS,
    grid: Grid | None = None,
    point: Marker = NO_MARKER,
) -> ValidationResult:
    """Dead-reckon one track from its first pose (aligned on the first `align` seconds).

    `grid` is the track's `make_grid`, when the caller validates several models on it. `point`: where
    the poses are of, off the axle, when they cannot be moved to it (positions without a heading,
    `trajectory.to_axle`): the odometry is moved to that point instead, and aligned on positions.
    """
    grid = grid or make_grid(track.enc_t, track.enc_r, track.enc_l, track.t)
    ds, dth = _increments(model, grid.phi_r, grid.phi_l)
    x, y, th = integrate(ds, dth, (0.0, 0.0, 0.0))
    c = grid.cam
    first = track.t <= track.t[0] + align
    if first.sum() < 1:
        first[0] = True
    xc, yc, thc = marker_point(x[c], y[c], th[c], point)
    x0, y0, th0 = align_pose0(xc, yc, thc, track, first)
    cs, sn = np.cos(th0), np.sin(th0)
    xr = cs * xc - sn * yc
    yr = sn * xc + cs * yc
    pos = np.hypot(track.x - (x0 + xr), track.y - (y0 + yr))
    head = wrap_angle(track.theta - (th[c] + th0))
    nominal_ds, _ = increments(theta_right=grid.phi_r, theta_left=grid.phi_l, params=nominal)
    return ValidationResult(track.t, pos, head, float(np.sum(np.abs(nominal_ds))))


def validate_tracks(
    tracks: list[Track],
    model: Odometry,
    nominal: Params,
    grids: list[Grid] | None = None,
    point: Marker = NO_MARKER,
) -> ValidationResult:
    grids = grids or [make_grid(t.enc_t, t.enc_r, t.enc_l, t.t) for t in tracks]
    return ValidationResult.combine(
        [validate_track(t, model, nominal, grid=g, point=point) for t, g in zip(tracks, grids, strict=True)]
    )


def validation_phase(data: SessionData, name: str | None = None) -> Phase:
    """The phase to validate on: `name`, else 'validation', else a session's only phase."""
    if name:
        return data.phase(name)
    if data.has_phase("validation"):
        return data.phase("validation")
    raise SessionError(
        f"session {data.id} has no 'validation' phase (it has: {', '.join(data.phase_names)}); record one "
        "or give --phase NAME"
    )


def validation_tracks(
    data: SessionData, phase: Phase, max_gap: float = DEFAULT_MAX_GAP, *, screened: TrackSet | None = None
) -> TrackSet:
    """The phase's tracks, screened as the identification data are (flips, wild poses, glitches);
    `screened`: those the caller's preparation made already (`preparation.prepare(validation=phase)`)."""
    ts = screened or prepare(data, dense=False, validation=phase, max_gap=max_gap).validation
    if ts is None or not ts.tracks:
        raise SessionError(
            f"the '{phase.name}' phase of session {data.id} has no usable camera poses with encoders; it "
            "cannot be validated"
        )
    return ts


def validate(
    data: SessionData, models: Mapping[str, Odometry], phase: str | None = None, *, marker: Marker = NO_MARKER
) -> dict[str, ValidationResult]:
    """Each odometry on the validation phase; `nominal` is always included, first.

    `marker`: the camera's point off the axle (an estimate's), by which the poses are moved first.
    """
    return validate_screened(data, models, phase, marker=marker)[0]


def validate_screened(
    data: SessionData,
    models: Mapping[str, Odometry],
    phase: str | None = None,
    *,
    marker: Marker = NO_MARKER,
    screened: TrackSet | None = None,
) -> tuple[dict[str, ValidationResult], TrackSet]:
    """`validate`, and the validation phase's tracks, whose screen's counts and warnings the caller reports:
    a flip or a wild pose dropped there is a camera fault too, and the operator should hear of it.
    `screened`: the phase's tracks, where the caller's preparation made them already."""
    ph = validation_phase(data, phase)
    screened = validation_tracks(data, ph, screened=screened)
    tracks, point = to_axle(screened.tracks, marker)
    grids = [make_grid(t.enc_t, t.enc_r, t.enc_l, t.t) for t in tracks]
    out = {"nominal": validate_tracks(tracks, data.nominal, data.nominal, grids, point)}
    for name, model in models.items():
        out[name] = validate_tracks(tracks, model, data.nominal, grids, point)
    return out, screened


def mean_square_difference(a: ValidationResult, b: ValidationResult) -> tuple[float, float]:
    """pos_rms(a)^2 - pos_rms(b)^2 over the same samples, and its standard error.

    The error series are serially correlated, so the standard error comes from
    means over blocks of NOISE_BLOCK seconds (inf with fewer than 3 blocks).
    """
    if a.t.size != b.t.size or a.t.size == 0:
        return math.nan, math.inf
    d = a.pos_err**2 - b.pos_err**2
    block = np.floor((a.t - a.t[0]) / NOISE_BLOCK).astype(int)
    _, index, counts = np.unique(block, return_inverse=True, return_counts=True)
    if counts.size < 3:
        return float(d.mean()), math.inf
    means = np.bincount(index, weights=d) / counts
    m = float(d.mean())
    se = math.sqrt(float(np.sum(counts**2 * (means - m) ** 2)) / d.size**2 * counts.size / (counts.size - 1))
    return m, se


def cross_validate(
    trackset: TrackSet,
    fitters: Mapping[str, Callable[[TrackSet], Odometry]],
    blocks: int = CV_BLOCKS,
) -> dict[str, Any]:
    """Time-blocked cross-validation: each block validated with parameters fitted on the others."""
    return cross_validation(trackset, fitters, blocks)[0]


def cross_validation(
    trackset: TrackSet,
    fitters: Mapping[str, Callable[[TrackSet], Odometry]],
    blocks: int = CV_BLOCKS,
    *,
    marker: Marker = NO_MARKER,
) -> tuple[dict[str, Any], dict[str, ValidationResult]]:
    """`cross_validate`'s summary, and each method's held-out errors (all blocks, time order).

    The held-out block's poses are moved to the axle by `marker` (the fits see them as recorded).
    """
    tracks = trackset.tracks
    t0 = min(t.t[0] for t in tracks)
    t1 = max(t.t[-1] for t in tracks)
    edges = np.linspace(t0, t1, blocks + 1)
    results: dict[str, list[ValidationResult]] = {"nominal": [], **{name: [] for name in fitters}}
    used = 0
    for a, b in itertools.pairwise(edges):
        test = [p for t in tracks if (p := t.between(a, b)) is not None]
        train = [p for t in tracks for p in (t.between(t.t[0], a), t.between(b, t.t[-1])) if p is not None]
        if not test or not train:
            continue
        train_set = trackset.subset(train)
        try:
            fitted = {name: fit(train_set) for name, fit in fitters.items()}
        except Exception:  # a fold whose training data cannot be fitted is left out
            continue
        used += 1
        test, point = to_axle(test, marker)
        grids = [make_grid(t.enc_t, t.enc_r, t.enc_l, t.t) for t in test]
        results["nominal"].append(validate_tracks(test, trackset.nominal, trackset.nominal, grids, point))
        for name, model in fitted.items():
            results[name].append(validate_tracks(test, model, trackset.nominal, grids, point))
    out: dict[str, Any] = {
        "kind": "time-blocked cross-validation",
        "note": "no validation phase: each time block is validated with parameters fitted on the others",
        "blocks": used,
    }
    series = {name: ValidationResult.combine(parts) for name, parts in results.items() if parts}
    for name, v in series.items():
        out[name] = v.summary()
    return out, series
