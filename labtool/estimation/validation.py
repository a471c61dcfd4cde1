"""Validation: dead-reckon data the estimate never saw and compare with the camera (the paper's Fig. 10).

The validation phase is dead-reckoned from its first pose with each set of
parameters -- nominal, every method's estimate, parameters the user gives --
and compared with the camera: position-error norm and heading error over
time, summarised as RMS, max, final value and final error per distance
travelled. The start pose is the camera's, averaged over the first two
seconds (aligning the odometry on them), so that one noisy camera frame does
not tilt the whole validation; after that the odometry runs free.

Before any of that the camera poses are moved to the axle by a marker pose, the same for every
odometry, and that pose is named (`ValidationMarker`: ml's or paper's fit, the configured one, one
the user gives, or the fit results.json recorded): a marker 10 mm off the axle that one validation
corrects and another does not shows as odometry error in the second, and the same parameters then
validate at 3 mm in `labtool estimate` and at 27 mm in `labtool validate`. `estimate` and
`validate` both go through `validate`, each with its marker named in its output.

Without a validation phase, `cross_validate` splits the identification data
into time blocks, fits on all but one and validates on that one. Its results
are labelled as cross-validation: they share the session's conditions and are
optimistic next to a separate validation run.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from labtool.errors import BadInput, SessionError
from labtool.estimation.preparation import prepare
from labtool.estimation.preparation.encoders import DEFAULT_MAX_GAP
from labtool.estimation.preparation.stages import session_marker
from labtool.estimation.result import MARKER_NAMES, Estimate, MarkerEstimate, jsonable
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
from labtool.files.text import printable
from labtool.kinematics.marker import MarkerMount
from labtool.kinematics.odometry import increments, integrate
from labtool.kinematics.params import Params
from labtool.session.data import Phase, SessionData
from labtool.session.format import RESULTS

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


# The methods whose fitted marker pose a validation uses, in the order it looks (ml reaches the bound).
FITTED_MARKER = ("ml", "paper")
_REWRITE = "delete the file or run `labtool estimate` to write it again"


@dataclass(frozen=True)
class ValidationMarker:
    """The marker pose a validation moves the camera poses to the axle by, and whose it is.

    `source`: "ml" or "paper" (that method's fit, in `labtool estimate`), "configured" (the
    tracker's: the poses as recorded), "given" (`validate --marker-pose F,L,YAW`) or
    "results.json (ml)" (the fit `estimate` recorded, which `validate` reads back). `correction`
    is the camera's point off the axle as the tracker was told (what `axle_from_marker` undoes),
    `configured` the mount the tracker was told; `mount` is where the marker then sits.
    """

    source: str
    configured: MarkerMount
    correction: Marker = NO_MARKER
    note: str = ""
    point: bool = False  # a pose source of positions only: its marker is a point, its yaw nothing

    def of_session(self, data: SessionData) -> ValidationMarker:
        """This marker pose, said of a point where the session's poses have no heading."""
        return self if data.pose_source.heading else replace(self, point=True)

    @property
    def mount(self) -> MarkerMount:
        return MarkerEstimate(self.configured, self.correction).mount

    def to_json(self) -> dict[str, Any]:
        """`validation_marker` of `estimate --json` and `validate --json` (docs/cli.md)."""
        m = self.mount
        out: dict[str, Any] = {
            "source": self.source,
            "forward": m.forward,
            "left": m.left,
            "yaw": None if self.point else m.yaw,
            "correction": dict(zip(MARKER_NAMES, self.correction, strict=True)),
        }
        if self.note:
            out["note"] = self.note
        return jsonable(out)

    @classmethod
    def as_configured(cls, configured: MarkerMount, note: str = "") -> ValidationMarker:
        return cls("configured", configured, NO_MARKER, note)

    @classmethod
    def at(cls, mount: MarkerMount, configured: MarkerMount, source: str = "given") -> ValidationMarker:
        """The marker at `mount` on the robot (forward, left, yaw from the axle midpoint), for a tracker
        told `configured`: the inverse of `MarkerEstimate.mount`."""
        dyaw = math.remainder(mount.yaw - configured.yaw, 2 * math.pi)
        cs, sn = math.cos(dyaw), math.sin(dyaw)
        df = mount.forward - (cs * configured.forward - sn * configured.left)
        dl = mount.left - (sn * configured.forward + cs * configured.left)
        return cls(source, configured, (df, dl, dyaw))

    @classmethod
    def of_estimates(cls, estimates: Mapping[str, Estimate], configured: MarkerMount) -> ValidationMarker:
        """ml's fitted marker pose, else paper's, else the configured one: what `labtool estimate` uses,
        the same for every method, so that what the validation compares is the odometry."""
        for name in FITTED_MARKER:
            est = estimates.get(name)
            if est is not None and est.marker is not None and est.marker.estimated:
                return cls(name, configured, est.marker.correction)
        return cls.as_configured(configured)

    @classmethod
    def of_results(
        cls, results: Mapping[str, Any], configured: MarkerMount, *, where: str
    ) -> ValidationMarker | None:
        """The fitted marker pose a results.json's validation used (its `validation_marker`; in one
        written before it had one, ml's fit, else paper's, as `of_estimates` chose), or None when no
        method fitted it. `where` names the file in the message of a value that is not a marker pose."""
        recorded = results.get("validation_marker")
        if isinstance(recorded, dict) and "source" in recorded:
            if recorded["source"] not in FITTED_MARKER:
                return None
            mount = _recorded_mount(recorded, f"{where}: validation_marker")
            return cls.at(mount, configured, f"results.json ({recorded['source']})")
        methods = results.get("methods")
        for name in FITTED_MARKER:
            method = methods.get(name) if isinstance(methods, dict) else None
            marker = method.get("marker") if isinstance(method, dict) else None
            if isinstance(marker, dict) and marker.get("estimated") is True:
                mount = _recorded_mount(marker, f"{where}: methods.{name}.marker")
                return cls.at(mount, configured, f"results.json ({name})")
        return None


def _recorded_mount(values: Mapping[str, Any], where: str) -> MarkerMount:
    """forward, left, yaw of a marker pose in results.json, checked as one typed on the command line."""
    numbers = [values.get(k) for k in MARKER_NAMES]
    if numbers[2] is None:  # a point's (positions without a heading): no yaw to move the headings by
        numbers[2] = 0.0
    if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in numbers):
        raise BadInput(f"{where} must hold forward, left and yaw as numbers; {_REWRITE}")
    try:
        return MarkerMount(forward=float(numbers[0]), left=float(numbers[1]), yaw=float(numbers[2]))
    except BadInput as exc:
        raise BadInput(f"{where}: {exc}; {_REWRITE}") from None


def marker_for(
    choice: str | MarkerMount | None,
    data: SessionData,
    results: Mapping[str, Any] | None,
    *,
    folder: Path,
) -> ValidationMarker:
    return _marker_for(choice, data, results, folder).of_session(data)


def _marker_for(
    choice: str | MarkerMount | None, data: SessionData, results: Mapping[str, Any] | None, folder: Path
) -> ValidationMarker:
    """The marker pose `labtool validate --marker-pose` asks for. `choice` None (the default): the fit
    `results` (the session's results.json, read by the caller) recorded, where it is this session's and
    has one, else the configured marker, with a note saying why; "estimated": that fit or BadInput;
    "configured": the poses as recorded; a `MarkerMount`: where the marker sits."""
    configured = session_marker(data)
    if isinstance(choice, MarkerMount):
        if data.pose_source.heading or choice.yaw == 0.0:
            return ValidationMarker.at(choice, configured)
        # Positions have no heading for a yaw to turn: the pose is validated as if no yaw were given,
        # and the marker line says so rather than print the yaw the user typed as if it counted.
        note = f"its yaw of {math.degrees(choice.yaw):.2f} deg is ignored, positions have no heading to turn"
        return replace(ValidationMarker.at(replace(choice, yaw=0.0), configured), note=note)
    if choice == "configured":
        return ValidationMarker.as_configured(configured)
    path = folder / RESULTS
    if results is None:
        why = f"{path} is missing or records no estimate"
    elif results.get("session") != data.id:
        why = f"{path} is session {results.get('session')}'s, not {data.id}'s"
    elif (damaged := _damaged_source(results, path)) is not None:
        why = damaged
    else:
        fitted = ValidationMarker.of_results(results, configured, where=str(path))
        if fitted is not None:
            return fitted
        why = f"{path} has no fitted marker pose (no method could fit it)"
    if choice == "estimated":
        raise BadInput(
            f"--marker-pose estimated: {why}; run `labtool estimate {folder}` first, or give "
            "--marker-pose configured or FORWARD,LEFT[,YAW_DEG]"
        )
    return ValidationMarker.as_configured(configured, why)


# The sources `labtool estimate` records in results.json's validation_marker: a fit, or the configured
# marker where no method could fit one (`ValidationMarker.of_estimates`).
RECORDED_SOURCES = (*FITTED_MARKER, "configured")


def _damaged_source(results: Mapping[str, Any], path: Path) -> str | None:
    """Why results.json's validation_marker.source cannot be read, or None when it can (or there is
    none): a value estimate never writes is damage, not a fit that failed, and is said as such."""
    recorded = results.get("validation_marker")
    if not isinstance(recorded, dict) or "source" not in recorded:
        return None
    source = recorded["source"]
    if isinstance(source, str) and source in RECORDED_SOURCES:
        return None
    shown = printable(repr(source))
    shown = shown if len(shown) <= 40 else shown[:37] + "..."
    return f"{path} is damaged: its validation_marker.source {shown} is none of {', '.join(RECORDED_SOURCES)}"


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
    x, y, th = aligned_odometry(track, model, align, grid, point)
    pos = np.hypot(track.x - x, track.y - y)
    head = wrap_angle(track.theta - th)
    nominal_ds, _ = increments(theta_right=grid.phi_r, theta_left=grid.phi_l, params=nominal)
    return ValidationResult(track.t, pos, head, float(np.sum(np.abs(nominal_ds))))


def aligned_odometry(
    track: Track,
    model: Odometry,
    align: float = ALIGN_SECONDS,
    grid: Grid | None = None,
    point: Marker = NO_MARKER,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The odometry of `model` at the track's camera times (x, y of `point`, the axle's heading), from
    the start pose that lays it best on the poses of the first `align` seconds.

    One helper for everything that draws or scores odometry against the poses (the validation, the
    report's and the CSV export's trajectories), so that they start where the validation starts: from
    a start pose averaged over seconds, not one noisy frame, and for positions without a heading from
    the direction of travel (`align_pose0`), where a first pose's NaN heading would leave no odometry.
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
    return x0 + (cs * xc - sn * yc), y0 + (sn * xc + cs * yc), th[c] + th0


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
    data: SessionData,
    models: Mapping[str, Odometry],
    phase: str | None = None,
    *,
    marker: ValidationMarker | None = None,
) -> dict[str, ValidationResult]:
    """Each odometry on the validation phase; `nominal` is always included, first.

    `marker`: the marker pose by which the poses are moved to the axle first (None: the configured
    one, the poses as recorded).
    """
    return validate_screened(data, models, phase, marker=marker)[0]


def validate_screened(
    data: SessionData,
    models: Mapping[str, Odometry],
    phase: str | None = None,
    *,
    marker: ValidationMarker | None = None,
    screened: TrackSet | None = None,
) -> tuple[dict[str, ValidationResult], TrackSet]:
    """`validate`, and the validation phase's tracks, whose screen's counts and warnings the caller reports:
    a flip or a wild pose dropped there is a camera fault too, and the operator should hear of it.
    `screened`: the phase's tracks, where the caller's preparation made them already. `labtool
    estimate` (the pipeline, pooled or not) and `labtool validate` both validate here, each naming
    its marker pose."""
    ph = validation_phase(data, phase)
    screened = validation_tracks(data, ph, screened=screened)
    correction = marker.correction if marker is not None else NO_MARKER
    tracks, point = to_axle(screened.tracks, correction)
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
    marker: ValidationMarker | None = None,
) -> tuple[dict[str, Any], dict[str, ValidationResult]]:
    """`cross_validate`'s summary, and each method's held-out errors (all blocks, time order).

    The held-out block's poses are moved to the axle by `marker` (None: as configured; the fits see
    them as recorded).
    """
    correction = marker.correction if marker is not None else NO_MARKER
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
        test, point = to_axle(test, correction)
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
