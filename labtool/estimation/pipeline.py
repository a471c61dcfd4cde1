"""One entry point for the CLI, the TUI and the experiment engine: every method that can run, checked.

`estimate_session` decides what the session can support (dense camera poses,
poses only at rest around trajectory phases, wheel speeds, closed squares),
checks that the data can identify the parameters and that the wiring is
right before anything is fitted, runs the methods, puts the Cramér-Rao bound
of the session's own trajectory beside them and validates each on data it
did not see. `SessionResults.to_json()` is the object of `labtool estimate
--json` and of results.json (docs/cli.md).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from labtool import __version__
from labtool.errors import BadInput, NotIdentifiable
from labtool.estimation.calibration_scale import CalibrationScale, session_scale
from labtool.estimation.calibration_scale import summary as scale_summary
from labtool.estimation.checks import (
    DEGENERATE,
    Lateral,
    blame_lateral,
    camera_still,
    degenerate,
    encoder_problem,
    glitch_warning,
    lateral_motion,
    plausibility,
    screening_fault,
    wiring_problem,
)
from labtool.estimation.crlb import Bound, cramer_rao
from labtool.estimation.identifiability import Identifiability, assess, assess_positions
from labtool.estimation.methods import endpoints, four_param, gyro, ml, paper, rls, umbmark, velocity
from labtool.estimation.preparation import Prepared, estimation_phases, prepare
from labtool.estimation.preparation.stages import session_marker
from labtool.estimation.preparation.wheels import WheelAngles
from labtool.estimation.result import Estimate, FourParamEstimate, jsonable
from labtool.estimation.tracks import MIN_TRACK_POSES, TrackSet
from labtool.estimation.trajectory import axle_from_marker
from labtool.estimation.units import units_problem
from labtool.estimation.validation import (
    ValidationMarker,
    ValidationResult,
    cross_validation,
    mean_square_difference,
    validate_screened,
)
from labtool.kinematics.marker import MAX_OFFSET
from labtool.kinematics.params import PARAM_NAMES, Params
from labtool.session.data import Phase, SessionData

METHODS = ("ml", "paper", "four_param", "rls", "velocity", "endpoints", "umbmark", "gyro")
# The methods the default is chosen from, in the order ties go (ml first: it reaches the bound).
DEFAULT_ORDER = ("ml", "paper", "endpoints", "velocity", "umbmark", "gyro")
TIE = 2.0  # standard errors within which two held-out errors are a tie ...
TIE_SHARE = 0.05  # ... if they also differ by less than this fraction
NEEDS = {
    "ml": "camera poses during the motion and encoder counts",
    "paper": "camera poses during the motion and encoder counts",
    "four_param": "camera poses during the motion and encoder counts",
    "rls": "camera poses during the motion and encoder counts",
    "velocity": "wheel speeds (speed_left, speed_right columns in encoders.csv) and camera poses",
    "endpoints": "phases of kind 'trajectory' with poses before and after each",
    "umbmark": "closed squares driven clockwise and counter-clockwise (path kind 'square')",
    "gyro": "a gyro (imu.csv) and encoder counts, with a tape-measured run (--distance T0,T1,METRES)",
}
# The methods that run on positions without a heading (a positioning system's): ml fits them, the gyro
# takes its heading from imu.csv; the others regress the poses' headings, and say why they did not run.
POSITIONS_ONLY = ("ml", "gyro")
NO_HEADING = {
    "paper": "the paper's step 1 regresses the poses' heading changes, and these poses have no heading",
    "four_param": "it regresses the poses' heading changes (the wiring check), and these poses have none",
    "rls": "it runs the paper's two steps recursively, and step 1 regresses heading changes these poses lack",
    "velocity": "it regresses the poses' heading rates, and these poses have no heading",
    "endpoints": "it fits the heading at each rest, and these poses have no heading",
    "umbmark": "it reads the heading error at the end of each square, and these poses have no heading",
}


@dataclass
class SessionResults:
    session: str
    nominal: Params
    ok: bool = True
    default: str | None = None
    default_reason: str = ""
    estimates: dict[str, Estimate] = field(default_factory=dict)
    four: FourParamEstimate | None = None
    rls: rls.RlsResult | None = None
    crlb: Bound | None = None
    crlb_noise: tuple[float, float] | None = None
    # The noise model of the bound and of ml, and its levels: the camera's white noise and, where the
    # residuals showed it, the wheels' slip (m per root metre rolled; docs/cli.md `noise`).
    noise: dict[str, Any] = field(default_factory=dict)
    identifiability: Identifiability | None = None
    validation: dict[str, ValidationResult] | None = None
    cross_validation: dict[str, Any] | None = None
    checks: dict[str, Any] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    data: dict[str, Any] = field(default_factory=dict)
    # The camera's clock beside the encoders': whose clock stamped the frames (the manifest's
    # camera.frame_times) and the time offset ml measured between them (docs/cli.md `camera`).
    camera: dict[str, Any] = field(default_factory=dict)
    # Each method's errors on data its fit never saw (validation, else cross-validation), by sample.
    held_out: dict[str, ValidationResult] = field(default_factory=dict)
    # Camera times and glitches the preparation found (`preparation`), for tests and benchmarks.
    screened: dict[str, Any] = field(default_factory=dict)
    # A pooled estimate (labtool.estimation.pooling): the sessions' ids, and each one's validation.
    sessions: list[str] | None = None
    validation_by_session: dict[str, dict[str, ValidationResult]] | None = None
    # The marker pose the validation (or cross-validation) moved the camera poses by; pooled, each session's.
    validation_marker: ValidationMarker | None = None
    validation_marker_by_session: dict[str, ValidationMarker] | None = None
    # What `checks.lateral_motion` found (None before it ran): the other checks' sentences defer to it.
    lateral: Lateral | None = None
    # The methods the session would feed but that cannot run on its kind of poses, each with why in a
    # sentence (positions without a heading: NO_HEADING); not an error: the others ran.
    not_run: dict[str, str] = field(default_factory=dict)

    @property
    def message(self) -> str:
        return self.identifiability.message if self.identifiability else ""

    def best(self) -> Estimate | None:
        return self.estimates.get(self.default or "")

    def restricted(self, method: str) -> SessionResults:
        """The same results with only one method (and nominal in validation), as --method asks."""
        keep = dict(self.estimates)
        out = SessionResults(**{**self.__dict__})
        out.estimates = {method: keep[method]} if method in keep else {}
        out.four = self.four if method == "four_param" else None
        out.rls = self.rls if method == "rls" else None
        out.default = method if (method in out.estimates or out.four is not None) else None
        out.default_reason = f"{method}: the only method asked for" if out.default else ""
        if self.validation is not None:
            out.validation = {k: v for k, v in self.validation.items() if k in ("nominal", method)}
        if self.validation_by_session is not None:
            out.validation_by_session = {
                sid: {k: v for k, v in val.items() if k in ("nominal", method)}
                for sid, val in self.validation_by_session.items()
            }
        if self.cross_validation is not None:
            cv = self.cross_validation
            out.cross_validation = {
                k: v for k, v in cv.items() if not isinstance(v, dict) or k in ("nominal", method)
            }
        return out

    def to_json(self) -> dict[str, Any]:
        crlb_std = self.crlb.std if self.crlb is not None else None
        methods: dict[str, Any] = {}
        for name, est in self.estimates.items():
            # UMBmark fixes the mean radius, so its spread is not comparable with an unbiased bound.
            methods[name] = est.to_json(None if name == "umbmark" else crlb_std)
            if name == "rls" and self.rls is not None:
                methods[name]["series"] = self.rls.series.decimated()
        if self.four is not None:
            methods["four_param"] = self.four.to_json()
        out: dict[str, Any] = {
            "session": self.session,
            **({"sessions": list(self.sessions)} if self.sessions is not None else {}),
            "ok": self.ok,
            "default": self.default,
            "default_reason": self.default_reason,
            "methods": methods,
            **({"not_run": dict(self.not_run)} if self.not_run else {}),
            "nominal": self.nominal.as_dict(),
        }
        if self.crlb is not None:
            out["crlb"] = {
                **dict(zip(PARAM_NAMES, self.crlb.std.tolist(), strict=True)),
                "cov": self.crlb.cov.tolist(),
                "sigma_xy": self.crlb_noise[0] if self.crlb_noise else None,
                "sigma_theta": self.crlb_noise[1] if self.crlb_noise else None,
                "model": self.noise.get("model", "white camera noise"),
            }
        else:
            out["crlb"] = None
        if self.noise:
            out["noise"] = self.noise
        out["identifiability"] = (
            self.identifiability.to_json()
            if self.identifiability
            else {"condition": None, "ok": self.ok, "message": ""}
        )
        if self.validation is not None:
            out["validation"] = {name: v.summary() for name, v in self.validation.items()}
        if self.validation_by_session is not None:
            out["validation"] = {
                sid: {name: v.summary() for name, v in val.items()}
                for sid, val in self.validation_by_session.items()
            }
        if self.cross_validation is not None:
            out["cross_validation"] = self.cross_validation
        if self.validation_marker is not None:
            out["validation_marker"] = self.validation_marker.to_json()
        if self.validation_marker_by_session is not None:
            out["validation_marker"] = {
                sid: m.to_json() for sid, m in self.validation_marker_by_session.items()
            }
        out["checks"] = self.checks
        out["warnings"] = list(dict.fromkeys(self.warnings))
        out["data"] = self.data
        if self.camera:
            out["camera"] = self.camera
        out["software"] = {"name": "labtool", "version": __version__}
        return jsonable(out)


# --------------------------------------------------------------------------- planning


@dataclass
class _Plan:
    counts: TrackSet | None
    speeds: TrackSet | None
    trajectory: list[Phase]
    squares: bool
    wheels: WheelAngles
    validation: TrackSet | None = None  # the validation phase's tracks, prepared in the same pass
    gyro: bool = False  # a gyro (imu.csv) beside moving wheels: the onboard method can run
    heading: bool = True  # False: the poses are positions only, which only POSITIONS_ONLY can fit

    @property
    def primary(self) -> TrackSet | None:
        """The dense tracks the checks look at: from counts, else from wheel speeds."""
        return self.counts or self.speeds

    def available(self) -> list[str]:
        out = []
        if self.counts is not None:
            out += ["ml", "paper", "four_param", "rls"]
        if self.speeds is not None:
            out.append("velocity")
        if self.trajectory:
            out.append("endpoints")
        if self.squares:
            out.append("umbmark")
        if self.gyro:
            out.append("gyro")
        return out if self.heading else [m for m in out if m in POSITIONS_ONLY]

    def skipped(self) -> list[str]:
        """The methods that would run here with a heading, and cannot on positions only."""
        if self.heading:
            return []
        return [m for m in replace(self, heading=True).available() if m not in POSITIONS_ONLY]


def _plan(data: SessionData, *, validation: bool = False) -> _Plan:
    """What the session supports, from one pass of the preparation (`preparation.prepare`): with
    `validation`, the validation phase's tracks too."""
    phase = data.phase("validation") if validation and data.has_phase("validation") else None
    prepared: Prepared = prepare(data, validation=phase)
    trajectory = [p for p in data.phases if p.is_trajectory]
    sq = umbmark.square_phases(data)
    wheels = prepared.wheels
    onboard = bool(estimation_phases(data)) and data.imu is not None and len(data.imu) > 2 and wheels.moves
    return _Plan(
        prepared.counts,
        prepared.speeds,
        trajectory,
        bool(sq["cw"] and sq["ccw"]),
        wheels,
        prepared.validation,
        onboard,
        data.pose_source.heading,
    )


def _gyro_spans(data: SessionData) -> list[tuple[float, float]]:
    return [(p.t0, p.t1) for p in estimation_phases(data)]


def _step1_rows(ts: TrackSet) -> np.ndarray:
    X, _ = paper.heading_increments(ts.tracks)
    return np.vstack(X) if X else np.empty((0, 2))


# --------------------------------------------------------------------------- the entry point


class _Unidentifiable(Exception):
    """Ends the pipeline with `ok` false: the message says which motion or wiring is at fault."""


def estimate_session(
    data: SessionData,
    methods: Sequence[str] | None = None,
    *,
    time_offset: bool | None = None,
    validation: bool = True,
    scale_std: float | None = None,
) -> SessionResults:
    """Every requested (default: every possible) method on a session, checked, bounded and validated.

    The steps, in order: plan what the session supports, check that the data identify the
    parameters and that the wiring is right (nothing is fitted before), fit, judge each result,
    choose the default, put the Cramér-Rao bound beside it, validate on data the fit never saw.
    `scale_std` overrides the camera calibration's scale uncertainty (calibration_scale.py).
    """
    return estimate_session_tracks(
        data, methods, time_offset=time_offset, validation=validation, scale_std=scale_std
    )[0]


def estimate_session_tracks(
    data: SessionData,
    methods: Sequence[str] | None = None,
    *,
    time_offset: bool | None = None,
    validation: bool = True,
    scale_std: float | None = None,
    carry_scale: bool = True,
) -> tuple[SessionResults, TrackSet | None]:
    """`estimate_session`, and the dense tracks it fitted (None without them): what pooling needs.

    Pooling asks for the sessions without the calibration's scale (`carry_scale` false): a common
    error does not average away, so it is added once to the pooled estimate. The sentences speak of
    the session's pose source (a scan matcher's poses are not a camera's: `PoseSource.reword`).
    """
    source = data.pose_source
    res, tracks = _estimate_session_tracks(data, methods, time_offset, validation, scale_std, carry_scale)
    res.warnings = [source.reword(w) for w in res.warnings]
    if res.identifiability is not None and res.identifiability.message:
        res.identifiability.message = source.reword(res.identifiability.message)
    return res, tracks


def _estimate_session_tracks(
    data: SessionData,
    methods: Sequence[str] | None,
    time_offset: bool | None,
    validation: bool,
    scale_std: float | None,
    carry_scale: bool,
) -> tuple[SessionResults, TrackSet | None]:
    scale = session_scale(data.camera, scale_std)
    res = SessionResults(data.id, data.nominal)
    res.warnings.extend(data.warnings)
    plan = _plan(data, validation=validation)
    wanted = _wanted(data, plan, methods)
    res.data = _data_summary(data, plan)
    res.camera = _camera_clock(data)
    skipped = _skipped_sentence(plan, data.pose_source.noun)
    if skipped:
        res.warnings.append(skipped)
        res.not_run = {m: NO_HEADING[m] for m in plan.skipped()}
    try:
        _check_identifiable(data, plan, res)
        _check_wiring(plan, wanted, res, data.ticks_per_rev)
        estimates = _fit(data, plan, wanted, res, time_offset=time_offset)
        _judge(estimates, data.nominal, res)
    except _Unidentifiable as stop:
        res.ok = False
        base = res.identifiability or Identifiability(math.inf, False, "")
        if base.ok or base.message != str(stop):
            res.identifiability = Identifiability(base.condition, False, str(stop), motion=base.motion)
        res.warnings = blame_lateral(res.warnings, res.lateral)
        return res, plan.counts
    res.estimates = {name: estimates[name] for name in METHODS if name in estimates}
    _marker_verdict(res)
    _bound(plan, res)
    if carry_scale:
        carry_calibration_scale(res, scale)
    if validation:
        _validate(data, plan, res)
    choose_default(res)
    res.camera.update(_time_offset(res))
    res.warnings = blame_lateral(res.warnings, res.lateral)
    return res, plan.counts


def _camera_clock(data: SessionData) -> dict[str, Any]:
    camera = data.manifest.get("camera")
    clock = camera.get("frame_times") if isinstance(camera, dict) else None
    return {"frame_times": clock if isinstance(clock, str) else None}


def _time_offset(res: SessionResults) -> dict[str, Any]:
    """ml's camera-encoder time offset: how late the camera's stamps are (s); the fitted value when
    ml fitted it, else its one-step probe, which ml judged too small to fit."""
    ml_est = res.estimates.get("ml")
    if ml_est is None:
        return {}
    fitted = bool(ml_est.extra.get("time_offset_fitted"))
    value = ml_est.extra.get("time_offset") if fitted else ml_est.extra.get("time_offset_probe")
    std = ml_est.extra.get("time_offset_std")
    return {
        "time_offset": float(value) if value is not None else None,
        "time_offset_std": float(std) if std is not None else None,
        "time_offset_fitted": fitted,
        "method": "ml",
    }


def _wanted(data: SessionData, plan: _Plan, methods: Sequence[str] | None) -> list[str]:
    """The methods to run: those asked for (each must be able to run here), else all that can."""
    available = plan.available()
    if not methods:
        return available
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise BadInput(f"unknown method '{unknown[0]}'; choose one of {', '.join(METHODS)}")
    missing = [m for m in methods if m not in available]
    if missing and missing[0] in plan.skipped():
        raise BadInput(
            f"method '{missing[0]}' cannot run on session {data.id}: it needs a heading, and the "
            f"{data.pose_source.noun}'s poses are positions only; use --method ml, which fits them"
        )
    if missing:
        raise BadInput(f"method '{missing[0]}' cannot run on session {data.id}: it needs {NEEDS[missing[0]]}")
    return list(methods)


def _check_identifiable(data: SessionData, plan: _Plan, res: SessionResults) -> None:
    """Can the motion identify the parameters? Sets `res.identifiability` and the data checks."""
    primary = plan.primary
    if data.distances and data.imu is None:  # a tape gives a gyro its scale; nothing else uses it
        res.warnings.append(
            f"the {len(data.distances)} tape-measured run(s) (--distance or session.json distances) are "
            "used only with a gyro (imu.csv), and this session has none: they were left out"
        )
    if primary is None and not plan.trajectory and not plan.squares and not plan.gyro:
        res.identifiability = Identifiability(math.inf, False, "")
        raise _Unidentifiable(_no_reference(data))
    glitches = plan.wheels.glitches
    res.screened = {"glitches": glitches, **(primary.screened if primary is not None else {})}
    if primary is not None:
        res.screened["used"] = (
            np.concatenate([t.t for t in primary.tracks]) if primary.tracks else np.empty(0)
        )
    res.checks["encoder_glitches"] = len(glitches)
    warning = glitch_warning(glitches)
    if warning:
        res.warnings.append(warning)
    problem = encoder_problem(glitches, len(data.encoders))
    if problem:
        res.identifiability = Identifiability(math.inf, False, "")
        res.checks["encoders"] = "glitching"
        raise _Unidentifiable(problem)
    if primary is not None:
        res.warnings.extend(primary.warnings)
        s = primary.stats
        res.checks.update(
            {
                "headings_unwrapped": int(s.get("headings_wrapped", 0)),
                "heading_flips_corrected": int(s.get("heading_flips_corrected", 0)),
                "heading_flips_dropped": int(s.get("heading_flips_dropped", 0)),
                "heading_flip_runs": int(s.get("heading_flip_runs", 0)),
                "undecided_headings_dropped": int(s.get("undecided_headings_dropped", 0)),
                "outlier_poses_dropped": int(s.get("outlier_poses_dropped", 0)),
                "hidden_turns": int(s.get("hidden_turns", 0)),
                "encoder_gaps": int(s.get("encoder_gaps", 0)),
                # The recorder's faults (`preparation.recorder`): left out, a frozen stream cut as a gap.
                "repeated_times_dropped": int(s.get("repeated_times", 0)),
                "repeated_poses_dropped": int(s.get("repeated_poses", 0)),
                "frozen_stretches": int(s.get("frozen_stretches", 0)),
                "frozen_seconds": round(float(s.get("frozen_seconds", 0.0)), 3),
            }
        )
        heading = plan.heading  # positions only: no step 1, the position-only model's information
        ident = (
            assess(_step1_rows(primary), data.nominal)
            if heading
            else assess_positions(primary.tracks, data.nominal)
        )
        if not ident.ok and s.get("frozen_stretches", 0):  # the cut left too little: say why first
            ident = replace(ident, message=(
                f"the pose stream froze {int(s['frozen_stretches'])} time(s), {s['frozen_seconds']:.1f} s in "
                "all (a tracker or motion capture that lost the robot repeats its last pose; those stretches "
                f"are gaps), and what is left cannot identify the parameters: {ident.message}"
            ))
        still = camera_still(primary)
        if still and ident.ok:
            res.identifiability = Identifiability(ident.condition, False, "", motion=ident.motion)
            raise _Unidentifiable(still)
        fault = screening_fault(primary)
        problem = fault[1] if fault else None
        if heading and (fault is None or fault[0] == "wild_positions") and not units_problem(
            primary.scales, data.ticks_per_rev
        ):  # sideways travel is measured along headings and in metres: only where both are right
            lateral = _check_lateral(primary, ident, res)
            if problem and lateral.verdict != "ok":  # sliding poses look wild: the sliding is the cause
                problem = lateral.sentence(refused=True)
        if problem and ident.ok:
            # Headings in degrees look wild to the screen: the unit, where a scale shows it, is the cause.
            problem = _unit_error(primary, data.ticks_per_rev, res) or problem
            ident = Identifiability(ident.condition, False, problem, motion=ident.motion)
            res.checks["headings"] = "inconsistent"
    elif plan.trajectory:
        A, _ = endpoints.step1_rows(endpoints.motions(data, plan.wheels, plan.trajectory), data.nominal)
        ident = assess(A, data.nominal, what="motions")
    elif plan.gyro and not plan.squares:  # the robot's own gyro is the only heading reference
        assert data.imu is not None
        ident = gyro.session_identifiability(
            plan.wheels, data.imu, _gyro_spans(data), data.distances, data.nominal
        )
    else:
        ident = Identifiability(1.0, True, "")
    res.identifiability = ident
    res.warnings.extend(ident.warnings)
    if not ident.ok:
        raise _Unidentifiable(ident.message)


def _no_reference(data: SessionData) -> str:
    """Why nothing can run: a gyro-only session whose gyro has (almost) no samples is named as such,
    not as a camera's missing poses."""
    if data.imu is not None and len(data.imu) <= 2 and not np.any(data.poses.is_ok):
        return (
            f"The gyro (imu.csv) holds {len(data.imu)} sample(s), and this session has no camera poses: "
            "the gyro's rate is integrated between encoder readings, so record (or import) the gyro "
            "throughout the motion."
        )
    return (
        "No phase of this session has camera poses together with moving wheels"
        + _missing_data(data)
        + ": record an identification phase with the camera on (or trajectory phases with poses at rest)."
    )


def _missing_data(data: SessionData) -> str:
    """Which of the data the dense methods need is missing, as a clause (', ...'), or ''."""
    phases = estimation_phases(data)
    if not phases:
        return ""
    enc, poses = data.encoders, data.poses
    in_enc = np.zeros(len(enc), dtype=bool)
    in_pose = np.zeros(len(poses), dtype=bool)
    for p in phases:
        in_enc |= (enc.t >= p.t0) & (enc.t <= p.t1)
        in_pose |= (poses.t >= p.t0) & (poses.t <= p.t1) & poses.is_ok
    n_enc, n_pose = int(in_enc.sum()), int(in_pose.sum())
    enc_times, pose_times = np.unique(enc.t[in_enc]).size, np.unique(poses.t[in_pose]).size
    if n_enc and enc_times < 2:
        return f" (all {n_enc} encoder readings share one time stamp)"
    if n_enc and np.ptp(enc.left[in_enc]) == 0 and np.ptp(enc.right[in_enc]) == 0:
        return f" (the encoder counts never change in {n_enc} readings: the wheels did not turn)"
    if n_pose > 1 and all(np.ptp(v[in_pose]) == 0 for v in (poses.x, poses.y, poses.theta)):
        return (
            f" (its {n_pose} camera poses are one pose repeated while the wheels turned: the pose stream "
            "is frozen, a tracker or motion capture that lost the robot and resends its last pose)"
        )
    if n_pose and pose_times < MIN_TRACK_POSES:
        if pose_times == n_pose:
            return f" (only {n_pose} camera pose(s) in it)"
        return f" (its {n_pose} camera poses are at only {pose_times} distinct time(s))"
    return ""


def _check_lateral(primary: TrackSet, ident: Identifiability, res: SessionResults) -> Lateral:
    """Before any fit: did the body slide sideways, which no differential drive does? Named first, so
    that no later check or fit blames slip, the camera or wild frames for it (`checks.lateral_motion`)."""
    lateral = lateral_motion(primary)
    res.checks["lateral_motion"] = lateral.record()
    res.lateral = lateral
    if lateral.verdict == "refused":
        res.identifiability = Identifiability(ident.condition, False, "", motion=ident.motion)
        raise _Unidentifiable(lateral.sentence())
    if lateral.verdict == "sideways":
        res.warnings.append(lateral.sentence())
    return lateral


def _check_wiring(plan: _Plan, wanted: list[str], res: SessionResults, ticks_per_rev: float) -> None:
    """Before any fit: the unconstrained 4-parameter fit shows swapped wheels and reversed encoders,
    then the camera's scales against the encoders show a unit error (`labtool.estimation.units`).

    A wiring fault spoils the scales too, so it is named first; only the catch-all verdict (signs
    that no wiring explains) gives way to a unit error, which can scramble the signs.
    """
    if plan.primary is None:
        return
    try:  # the 4-parameter fit regresses headings: positions only have none to tell the wiring by
        four: FourParamEstimate | None = four_param.estimate(plan.primary) if plan.heading else None
    except np.linalg.LinAlgError:
        four = None
    problem = wiring_problem(four) if four is not None else None
    if four is not None:
        res.checks["wheels"] = problem[0] if problem else "ok"
    scrambled = problem is not None and problem[0] == "inconsistent_signs"
    if problem and not (scrambled and units_problem(plan.primary.scales, ticks_per_rev)):
        raise _Unidentifiable(problem[1])
    unit_error = _unit_error(plan.primary, ticks_per_rev, res)
    if unit_error:
        raise _Unidentifiable(unit_error)
    if four is None or "four_param" not in wanted:
        return
    res.four = four
    if abs(four.consistency) > 4.0 * four.consistency_std and abs(four.consistency_relative) > 0.002:
        z = abs(four.consistency) / four.consistency_std
        res.warnings.append(
            f"the 4-parameter fit violates the physical model (c11 c22 + c12 c21 = "
            f"{four.consistency_relative * 100:+.2f} % of c11 c22, {z:.0f} sigma): is the marker "
            "centred on the wheel axle? do the wheels slip in turns?"
        )


def _unit_error(primary: TrackSet, ticks_per_rev: float, res: SessionResults) -> str | None:
    """The camera's scales against the encoders into `checks`; the sentence when they show a unit error."""
    units = units_problem(primary.scales, ticks_per_rev)
    res.checks.update(primary.scales.record())
    res.checks["units"] = units[0] if units else "ok"
    return units[1] if units else None


def _fit(
    data: SessionData, plan: _Plan, wanted: list[str], res: SessionResults, *, time_offset: bool | None
) -> dict[str, Estimate]:
    """Run the wanted methods; a method that cannot run on these data says so in a warning.

    endpoints runs first: where it ran, it is one of ml's starts.
    """
    est: dict[str, Estimate] = {}
    if "endpoints" in wanted:
        try:
            est["endpoints"] = endpoints.estimate(data, plan.wheels, plan.trajectory)
            res.warnings.extend(est["endpoints"].diagnostics.get("warnings", []))
        except DEGENERATE as exc:
            if plan.primary is None:
                raise _Unidentifiable(_degenerate_motions("endpoints", exc)) from None
            res.warnings.append(f"endpoints could not run: {_degenerate_motions('endpoints', exc)}")
        except NotIdentifiable as exc:
            if plan.primary is None:
                raise _Unidentifiable(str(exc)) from None
            res.warnings.append(f"endpoints could not run: {exc}")
    if plan.counts is not None and ({"paper", "ml", "rls"} & set(wanted)):
        starts = [("nominal", data.nominal)]
        if "endpoints" in est:
            starts.append(("endpoints", est["endpoints"].params))
        est.update(_fit_dense(plan.counts, wanted, res, time_offset=time_offset, starts=tuple(starts)))
    if "velocity" in wanted and plan.speeds is not None:
        try:
            est["velocity"] = velocity.estimate(plan.speeds)
        except DEGENERATE as exc:
            if plan.counts is None:
                raise _Unidentifiable(degenerate(plan.speeds, "velocity", exc)) from None
            res.warnings.append(f"velocity could not run: {degenerate(plan.speeds, 'velocity', exc)}")
    if "gyro" in wanted and data.imu is not None:
        _fit_gyro(data, plan, est, res)
    if "umbmark" in wanted:
        try:
            est["umbmark"] = umbmark.estimate(data, plan.wheels, _sigma_hint(est))
        except DEGENERATE as exc:
            res.warnings.append(f"umbmark could not run: {_degenerate_motions('umbmark', exc)}")
        except NotIdentifiable as exc:
            res.warnings.append(f"umbmark could not run: {exc}")
    return est


def _fit_gyro(data: SessionData, plan: _Plan, est: dict[str, Estimate], res: SessionResults) -> None:
    """The robot's own gyro and the tape-measured runs (methods/gyro.py): where nothing else ran, its
    failure is the session's (exit 5), else a warning."""
    assert data.imu is not None
    try:
        est["gyro"] = gyro.estimate(plan.wheels, data.imu, _gyro_spans(data), data.distances, data.nominal)
        res.checks["gyro_wild_increments"] = est["gyro"].diagnostics["wild_increments"]
        res.warnings.extend(est["gyro"].diagnostics.get("warnings", []))
    except (NotIdentifiable, *DEGENERATE) as exc:
        why = str(exc) if isinstance(exc, NotIdentifiable) else f"its fit is singular ({exc})"
        if not est and plan.primary is None:
            raise _Unidentifiable(why) from None
        res.warnings.append(f"gyro could not run: {why}")


def _fit_dense(
    counts: TrackSet,
    wanted: list[str],
    res: SessionResults,
    *,
    time_offset: bool | None,
    starts: tuple[tuple[str, Params], ...] = (),
) -> dict[str, Estimate]:
    """paper, then ml started from it and from the other starts, and the recursive estimator.

    rls needs neither paper nor ml, so it runs on a second thread beside ml: their numpy work on
    whole arrays releases the GIL, and on a machine with a free core an hour's session is 0.1 s
    sooner (bench/speed.py). The results are the same numbers either way, and in the same order.
    """
    if not counts.pose_source.heading:  # positions only: no paper (its step 1 is the heading's)
        est = {"paper": ml.start_at(*starts[0])}
        starts = starts[1:]
    else:
        try:
            est = {"paper": paper.estimate(counts)}
        except DEGENERATE as exc:
            raise _Unidentifiable(degenerate(counts, "paper", exc)) from None
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="labtool-rls") as pool:
        rls_run = pool.submit(rls.estimate, counts) if "rls" in wanted else None
        if "ml" in wanted:
            try:
                options = ml.MLOptions(time_offset=time_offset, starts=starts)
                est["ml"] = ml.estimate(counts, est["paper"], options)
                res.warnings.extend(est["ml"].diagnostics.get("warnings", []))
            except (ValueError, *DEGENERATE) as exc:
                if not counts.pose_source.heading:  # nothing else fits positions only
                    raise _Unidentifiable(degenerate(counts, "ml", exc)) from None
                res.warnings.append(f"ml could not run ({exc or type(exc).__name__}); paper is the default")
        if rls_run is not None:
            try:
                res.rls = rls_run.result()
                est["rls"] = res.rls.estimate
            except (ValueError, *DEGENERATE) as exc:
                res.warnings.append(f"rls could not run ({exc or type(exc).__name__})")
    if "paper" not in wanted:
        del est["paper"]
    return est


def _skipped_sentence(plan: _Plan, noun: str) -> str | None:
    """What positions only leave out, in one sentence for the warnings: the paper's step 1 and every
    other method that needs a heading, and how ml fits the positions instead."""
    skipped = plan.skipped()
    if plan.heading:
        return None
    others = [m for m in skipped if m != "paper"]
    also = f"; {', '.join(others)} need a heading too and did not run" if others else ""
    return (
        f"the {noun}'s poses are positions only (no heading): the paper's step 1 regresses heading "
        f"changes, so paper did not run{also}; ml fitted the positions alone, with each track's start "
        "heading as a nuisance and no heading residual, started from the nominal parameters"
    )


def _judge(est: dict[str, Estimate], nominal: Params, res: SessionResults) -> None:
    """A non-physical result is left out with a warning; an implausible one is a warning.

    The wiring was checked before any fit, so one method's negative radius is that method's
    failure (rls on a short session with slip), not the robot's: the others are reported. Only
    when none is physical does the session end without an estimate.
    """
    bad = {name: e for name, e in est.items() if not e.params.is_physical() or _marker_ran_away(e)}
    if bad and len(bad) == len(est):
        name, e = next(iter(bad.items()))
        if _marker_ran_away(e):
            raise _Unidentifiable(_runaway(e))
        raise _Unidentifiable(
            f"{name} gives a non-physical result ({_mm_list(e.params)}): the wheel columns may be "
            "swapped or an encoder may count backwards; check the wiring."
        )
    for name, e in bad.items():
        del est[name]
        if name == "rls":
            res.rls = None
        if _marker_ran_away(e):
            said = _runaway(e)
            res.warnings.append(f"{said[0].lower()}{said[1:].rstrip('.')}; {name} is left out")
            continue
        res.warnings.append(
            f"{name} gives a non-physical result ({_mm_list(e.params)}) and is left out: the other "
            "methods are physical and the wiring check passed"
        )
    for name, e in est.items():
        warning = plausibility(e.params, nominal, name)
        if warning:
            res.warnings.append(warning)


def _marker_ran_away(e: Estimate) -> bool:
    """A fitted marker pose further from the axle than any marker is mounted: the fit ran away."""
    if e.marker is None or not e.marker.estimated:
        return False
    df, dl, _ = e.marker.correction
    c = e.marker.configured
    return max(abs(df + c.forward), abs(dl + c.left)) > MAX_OFFSET or not math.isfinite(df + dl)


def _runaway(e: Estimate) -> str:
    df, dl, _ = e.marker.correction if e.marker is not None else (0.0, 0.0, 0.0)
    return (
        f"{e.method}'s fitted marker pose ran away ({df * 1000:.0f} mm forward, {dl * 1000:.0f} mm left of "
        f"where it was configured, beyond the {MAX_OFFSET:g} m any marker sits from the axle): the data "
        "cannot tell the marker's offset from the wheel radii (too little turning, or turning that the "
        "encoders do not see); drive turns both ways, as on the generic or figure8 path."
    )


def _degenerate_motions(method: str, exc: BaseException) -> str:
    return (
        f"{method}'s equations are singular ({exc or type(exc).__name__}): its motions are all alike "
        "(one turn direction, one curvature, or none at all); record motions of different curvature, "
        "turning both ways"
    )


def _marker_verdict(res: SessionResults) -> None:
    """Whether the marker's pose was estimated (ml's say, else paper's), in the identifiability object."""
    est = res.estimates.get("ml") or res.estimates.get("paper")
    if est is None or est.marker is None or res.identifiability is None:
        return
    if not est.marker.estimated:
        res.identifiability.marker_not_identified(est.marker.note)
        return
    res.identifiability.marker = True
    std = est.marker.std
    df, dl, _ = est.marker.correction
    if std is None or math.hypot(df, dl) < max(3.0 * math.hypot(std[0], std[1]), 0.0005):
        return
    # The 4-parameter model has no marker: its consistency residual sees the offset that ml fitted.
    mount = est.marker.mount
    for i, w in enumerate(res.warnings):
        if w.startswith("the 4-parameter fit violates") and "is the marker centred" in w:
            res.warnings[i] = w.split(": is the marker centred")[0] + (
                f": the marker is off the wheel axle ({est.method} finds {mount.describe()}), which "
                f"{est.method} estimates and the 4-parameter model does not; if it is not, do the wheels "
                "slip in turns?"
            )


def choose_default(res: SessionResults) -> None:
    """The default by out-of-sample evidence: the lowest held-out error, ties going to ml.

    Held out is the validation phase where there is one, else the time-blocked
    cross-validation. A method whose error is within TIE standard errors of the
    lowest (`validation.mean_square_difference`) and within TIE_SHARE of it ties
    with it, and ties go in DEFAULT_ORDER. Without held-out data, DEFAULT_ORDER
    alone decides.
    """
    candidates = [m for m in DEFAULT_ORDER if m in res.estimates]
    if not candidates:
        res.default = "four_param" if res.four is not None else None
        res.default_reason = "four_param: no physical method could run" if res.default else ""
        return
    validated = res.validation is not None or res.validation_by_session is not None
    kind = "validation" if validated else "cross-validation"
    scored = [m for m in candidates if m in res.held_out]
    if not scored:
        res.default = candidates[0]
        res.default_reason = (
            f"{res.default}: no held-out data to compare the methods on (no validation phase, no "
            "cross-validation), so the first that ran of " + ", ".join(DEFAULT_ORDER)
        )
        return
    rms = {m: float(np.sqrt(np.mean(res.held_out[m].pos_err ** 2))) for m in scored}
    best = min(scored, key=lambda m: rms[m])
    for m in scored:
        diff, se = mean_square_difference(res.held_out[m], res.held_out[best])
        if m == best or (diff <= TIE * se and rms[m] <= (1.0 + TIE_SHARE) * rms[best]):
            res.default = m
            break
    res.default_reason = _reason(res.default or best, best, rms, kind, res.held_out)


def _reason(chosen: str, best: str, rms: dict[str, float], kind: str, held_out: dict) -> str:
    others = ", ".join(f"{m} {v * 1000:.1f} mm" for m, v in rms.items() if m != chosen)
    if len(rms) == 1:
        return f"{chosen}: the only method with a {kind} error ({rms[chosen] * 1000:.1f} mm RMS)"
    if chosen == best:
        return f"{chosen}: lowest {kind} error, {rms[chosen] * 1000:.1f} mm RMS ({others})"
    _, se = mean_square_difference(held_out[chosen], held_out[best])
    noise = math.sqrt(TIE * se + rms[best] ** 2) - rms[best]
    return (
        f"{chosen}: its {kind} error, {rms[chosen] * 1000:.1f} mm RMS, is within the noise "
        f"(+{noise * 1000:.1f} mm) of the lowest, {best}'s {rms[best] * 1000:.1f} mm, and ties go to "
        f"{chosen} ({others})"
    )


def _bound(plan: _Plan, res: SessionResults) -> None:
    """The Cramér-Rao bound of the session's own trajectory and noise, at the best estimate."""
    if plan.counts is None and "gyro" in res.estimates:  # the gyro's model: its information at its fit
        d = res.estimates["gyro"].diagnostics
        res.crlb = Bound.from_cov(np.array(d.pop("crlb_cov")))
        res.noise = {
            "model": d["model"],
            "gyro_sigma": d["gyro_sigma"],
            "gyro_bias": d["gyro_bias"],
            "gyro_noise_density": d["gyro_noise_density"],
        }
        if res.identifiability is not None:
            res.identifiability.condition_full = res.crlb.condition
        return
    if plan.counts is None or not res.estimates:
        return
    ref = res.estimates.get("ml") or res.estimates.get("paper") or next(iter(res.estimates.values()))
    sxy = float(ref.diagnostics.get("sigma_xy") or 0.0)
    sth = float(ref.diagnostics.get("sigma_theta") or 0.0)
    if sxy <= 0 or (sth <= 0 and "crlb_cov" not in ref.diagnostics):  # positions only: no sigma_theta
        return
    if "crlb_cov" in ref.diagnostics:  # ml computed it at its estimate already
        res.crlb = Bound.from_cov(np.array(ref.diagnostics.pop("crlb_cov")))
    else:
        fitted = ref.marker.correction if ref.marker is not None and ref.marker.estimated else None
        res.crlb = cramer_rao(plan.counts.tracks, ref.params, sxy, sth, marker=fitted)  # in ml's windows
    res.crlb_noise = (sxy, sth if sth > 0 else math.nan)  # positions only: no heading noise (null)
    res.noise = noise_summary(ref)
    if res.identifiability is not None:
        res.identifiability.condition_full = res.crlb.condition


def carry_calibration_scale(res: SessionResults, scale: CalibrationScale) -> None:
    """Every estimate's covariance and the bound widened by the calibration's scale (calibration_scale.py),
    and `noise.scale` saying by how much and where it dominates."""
    ref = res.estimates.get("ml") or res.estimates.get("paper") or next(iter(res.estimates.values()), None)
    if scale.std > 0:
        for est in res.estimates.values():
            est.cov = est.cov + scale.added_cov(est.params.as_array())
        if res.crlb is not None and ref is not None:
            res.crlb = Bound.from_cov(res.crlb.cov + scale.added_cov(ref.params.as_array()))
    if ref is not None:
        res.noise["scale"] = scale_summary(scale, ref.params.as_array(), ref.cov)


def noise_summary(est: Estimate) -> dict[str, Any]:
    """The noise model an estimate was fitted with, and its levels (`noise` in results.json)."""
    d = est.diagnostics
    return {
        "model": d.get("model", "white camera noise"),
        "sigma_xy": d.get("sigma_xy"),
        "sigma_theta": d.get("sigma_theta"),
        "slip_m_per_sqrt_m": d.get("slip_m_per_sqrt_m", 0.0 if d.get("model") else None),
        "slip_evidence": d.get("slip_evidence"),
    }


def _mm_list(p: Params) -> str:
    return ", ".join(f"{v * 1000:.3f} mm" for v in p.as_array())


def _sigma_hint(est: dict[str, Estimate]) -> float | None:
    for name in ("ml", "paper"):
        if name in est:
            return float(est[name].diagnostics.get("sigma_xy") or 0.0) or None
    return None


def _validate(data: SessionData, plan: _Plan, res: SessionResults) -> None:
    """Each method on data its fit never saw; the camera poses there moved to the axle with the marker's
    estimated pose (the same for every method, `ValidationMarker.of_estimates`), so that what is
    compared is the odometry, and named in `validation_marker`, so that `labtool validate` can use
    the same."""
    if plan.primary is None and "gyro" in res.estimates and not np.any(data.poses.is_ok):
        res.checks["validation"] = (
            "none: no camera poses to validate on (the gyro's own bound is the yardstick)"
        )
        return
    models: dict[str, Params | np.ndarray] = {name: e.params for name, e in res.estimates.items()}
    if res.four is not None:
        models["four_param"] = res.four.c
    marker = ValidationMarker.of_estimates(res.estimates, session_marker(data)).of_session(data)
    if marker.source != "configured":
        res.checks["validation_marker"] = marker.source
    if data.has_phase("validation"):
        try:
            res.validation, screened = validate_screened(
                data, models, marker=marker, screened=plan.validation
            )
            res.held_out = dict(res.validation)
            res.validation_marker = marker
            _record_validation_screen(screened, res)
        except BadInput as exc:
            res.warnings.append(f"no validation: {exc}")
        return
    if plan.counts is None:
        return
    fitters: dict[str, Any] = {}
    if plan.heading and ("paper" in res.estimates or "ml" in res.estimates):  # paper needs a heading
        fitters["paper"] = _paper_refit(res.estimates.get("paper"))
    refit = res.estimates["ml"].refit if "ml" in res.estimates else None
    if refit is not None:
        fitters["ml"] = lambda ts: refit.on(np.concatenate([t.t for t in ts.tracks]))
    if fitters:
        res.cross_validation, res.held_out = cross_validation(plan.counts, fitters, marker=marker)
        res.validation_marker = marker


VALIDATION_CHECKS = ("heading_flips_corrected", "heading_flips_dropped", "outlier_poses_dropped")


def _record_validation_screen(screened: TrackSet, res: SessionResults) -> None:
    """What the screen repaired in the validation phase: as `validation_*` checks, and its warnings."""
    for key in VALIDATION_CHECKS:
        res.checks[f"validation_{key}"] = int(screened.stats.get(key, 0))
    res.warnings.extend(f"in the validation phase, {w}" for w in screened.warnings)


def _paper_refit(est: Estimate | None) -> Any:
    """paper on a cross-validation fold: with the marker the whole session's paper found, held (a
    nuisance of the fold's fit, as ml's `Refit` holds it to first order), so that a fold costs the
    plain step 2."""
    found = est is not None and est.marker is not None and est.marker.estimated
    marker = est.marker.correction if found and est is not None and est.marker is not None else None
    if marker is None:
        return lambda ts: paper.estimate(ts).params

    def fit(ts: TrackSet) -> Params:
        moved = ts.subset([axle_from_marker(t, marker) for t in ts.tracks])
        return paper.estimate(moved, marker=False).params

    return fit


def _data_summary(data: SessionData, plan: _Plan) -> dict[str, Any]:
    ts = plan.counts or plan.speeds
    out: dict[str, Any] = {
        "phases": list(data.phase_names),
        "duration": data.duration,
        "poses": len(data.poses),
        "encoder_readings": len(data.encoders),
    }
    if ts is not None:
        out.update(
            {
                "poses_used": ts.n_poses,
                "tracks": len(ts.tracks),
                "identification_seconds": ts.duration,
            }
        )
    if len(data.poses):  # what recorded them: the tables name it (a scan matcher's noise is no camera's)
        out["pose_source"] = data.pose_source.record()
    if plan.trajectory:
        out["motions"] = len(plan.trajectory)
    if data.imu is not None:
        out["imu_samples"] = len(data.imu)
        out["distances"] = len(data.distances)
    wheels = data.wheel_noise
    if wheels.averaged:  # a skid-steer's sides: the wheelbase is what its turning shows, not the track
        out["wheels_per_side"] = list(wheels.wheels_per_side)
        out["wheelbase"] = "effective"
    return out
