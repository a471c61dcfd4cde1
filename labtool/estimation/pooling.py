"""Several sessions of one robot pooled into one estimate of its three parameters (docs/estimation.md).

Each session is first estimated on its own (`pipeline.estimate_session_tracks`:
its checks, its noise, its marker, its time offset), so a session that could
not be trusted alone names itself and stops the pooling. The pooled ml is then
the joint fit of all the camera poses (`ml.estimate_pooled`): the radii and
wheelbase are shared, every session keeps its own start poses, time base,
camera noise and marker. Every other method that ran in every session is
pooled as the inverse-covariance weighted mean of its sessions' estimates
(with the full covariance: the three parameters are 0.96-0.99 correlated).
The bound is the Cramér-Rao bound of all the data. Each session's validation
phase is validated with the pooled parameters, its poses moved to the axle by
that session's own marker; the default is chosen on those held-out errors
together. Nothing is written into the sessions.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from labtool.errors import BadInput, NotIdentifiable
from labtool.estimation.calibration_scale import session_scale
from labtool.estimation.crlb import Bound
from labtool.estimation.identifiability import Identifiability, assess, assess_positions
from labtool.estimation.methods import ml, paper
from labtool.estimation.pipeline import (
    METHODS,
    SessionResults,
    carry_calibration_scale,
    choose_default,
    estimate_session,
    estimate_session_tracks,
)
from labtool.estimation.preparation.stages import session_marker
from labtool.estimation.result import Estimate
from labtool.estimation.slip import MODEL as SLIP_MODEL
from labtool.estimation.slip import MODEL_POSITIONS as SLIP_MODEL_POSITIONS
from labtool.estimation.stats import symmetric
from labtool.estimation.tracks import TrackSet
from labtool.estimation.validation import ValidationMarker, ValidationResult, validate
from labtool.kinematics.params import Params
from labtool.session.data import SessionData

# Methods whose sessions' estimates are pooled by their inverse-covariance mean (ml is fitted jointly;
# four_param is not a physical model). The gyro's covariance is its model's inverse Fisher information,
# and the sessions' gyros and tapes are independent: their mean is the joint fit to first order.
MEANS = ("paper", "rls", "velocity", "endpoints", "umbmark", "gyro")
SAME_NOMINAL = 1e-9  # m: sessions of one robot share its nominal parameters

Single = tuple[SessionData, SessionResults, TrackSet | None]  # a session, its own results, its dense tracks


def estimate_sessions(
    datas: Sequence[SessionData],
    methods: Sequence[str] | None = None,
    *,
    time_offset: bool | None = None,
    scale_std: float | None = None,
) -> SessionResults:
    """One estimate from several sessions of one robot; a single session is `estimate_session`'s.

    The sessions are taken to share one camera calibration, so its scale error is common to all
    of them: the largest of their scale figures is added once, after pooling (calibration_scale.py).
    """
    if len(datas) == 1:
        return estimate_session(datas[0], methods, time_offset=time_offset, scale_std=scale_std)
    _check_one_robot(datas)
    if methods and "four_param" in methods:
        raise BadInput(
            "four_param cannot be pooled (it is not a physical model): estimate each session alone"
        )
    ids = [d.id for d in datas]
    res = SessionResults("+".join(ids), datas[0].nominal, sessions=ids)
    singles: list[Single] = []
    for data in datas:
        single, counts = estimate_session_tracks(
            data, methods, time_offset=time_offset, validation=False, carry_scale=False
        )
        singles.append((data, single, counts))
        res.warnings.extend(f"session {data.id}: {w}" for w in single.warnings)
        res.checks[data.id] = single.checks
        res.data[data.id] = single.data
        if not single.ok:
            res.ok = False
            base = single.identifiability or Identifiability(math.inf, False, "")
            message = f"Session {data.id} cannot be pooled: {single.message}"
            res.identifiability = Identifiability(base.condition, False, message, motion=base.motion)
            return res
    res.identifiability = _identifiability(singles)
    common = [m for m in METHODS if all(m in s.estimates for _, s, _ in singles)]
    _pool_ml(singles, common, res, time_offset)
    for name in MEANS:
        if name in common:
            each = [(d.id, s.estimates[name]) for d, s, _ in singles]
            res.estimates[name] = inverse_covariance_mean(name, each)
    skipped = [m for m in METHODS if m not in common and any(m in s.estimates for _, s, _ in singles)]
    if skipped:
        res.warnings.append(
            f"{', '.join(skipped)} ran in only some of the sessions and is not pooled; estimate those alone"
        )
    res.estimates = {name: res.estimates[name] for name in METHODS if name in res.estimates}
    if not res.estimates:  # never an empty success: say which methods ran where
        ran = {d.id: ", ".join(s.estimates) or "none" for d, s, _ in singles}
        res.ok = False
        res.identifiability = Identifiability(
            math.inf,
            False,
            "No method ran in every session, so nothing can be pooled ("
            + "; ".join(f"{sid}: {names}" for sid, names in ran.items())
            + "): pool sessions of one reference (all camera, or all gyro), or estimate each alone",
        )
        return res
    if res.crlb is None and "gyro" in res.estimates:
        _gyro_bound(singles, res)
    scales = [session_scale(d.camera, scale_std) for d in datas]
    carry_calibration_scale(res, max(scales, key=lambda sc: sc.std))
    _validate(singles, res)
    choose_default(res)
    return res


def _check_one_robot(datas: Sequence[SessionData]) -> None:
    seen: set[str] = set()
    for d in datas:
        if d.id in seen:
            raise BadInput(f"session {d.id} is given twice: pool different sessions")
        seen.add(d.id)
    first = datas[0]
    for d in datas[1:]:
        if np.any(np.abs(d.nominal.as_array() - first.nominal.as_array()) > SAME_NOMINAL):
            raise BadInput(
                f"sessions {first.id} and {d.id} have different nominal parameters, so they are not of one "
                "robot: pool only sessions of the same robot"
            )


def _identifiability(singles: list[Single]) -> Identifiability:
    """The step-1 condition of all the sessions' increments together; where a session's poses are
    positions only, that of the positions-only information of all the tracks together."""
    tracksets = [ts for _, _, ts in singles if ts is not None and ts.tracks]
    if not all(ts.pose_source.heading for ts in tracksets):
        return assess_positions([t for ts in tracksets for t in ts.tracks], singles[0][0].nominal)
    rows = [np.vstack(paper.heading_increments(ts.tracks)[0]) for ts in tracksets]
    if not rows:
        first = singles[0][1].identifiability
        return first or Identifiability(1.0, True, "")
    return assess(np.vstack(rows), singles[0][0].nominal)


def _pool_ml(
    singles: list[Single],
    common: list[str],
    res: SessionResults,
    time_offset: bool | None,
) -> None:
    if "ml" not in common:
        return
    parts = [(d.id, ts, s.estimates["ml"]) for d, s, ts in singles if ts is not None]
    if len(parts) < len(singles):
        return
    if any(e.diagnostics.get("model") in (SLIP_MODEL, SLIP_MODEL_POSITIONS) for _, _, e in parts):
        res.estimates["ml"] = _pool_with_slip([(sid, e) for sid, _, e in parts], res)
        return
    try:
        est = ml.estimate_pooled(parts, ml.MLOptions(time_offset=time_offset))
    except (ValueError, np.linalg.LinAlgError) as exc:
        res.warnings.append(
            f"the pooled ml could not run ({exc}); the sessions' estimates are averaged instead"
        )
        est = inverse_covariance_mean("ml", [(d.id, s.estimates["ml"]) for d, s, _ in singles])
        est.diagnostics["crlb_cov"] = None
    res.estimates["ml"] = est
    crlb = est.diagnostics.pop("crlb_cov", None)
    if crlb is not None:
        res.crlb = Bound.from_cov(np.array(crlb))
        if res.identifiability is not None:
            res.identifiability.condition_full = res.crlb.condition
    if res.identifiability is not None:
        res.identifiability.marker = all(
            bool(m.get("estimated")) for m in (est.extra.get("marker") or {}).values()
        )


def _gyro_bound(singles: list[Single], res: SessionResults) -> None:
    """The bound of gyro sessions pooled: their informations summed (each session's own bound, the
    inverse Fisher information of its gyro model at its fit), and the noise of each gyro."""
    bounds = [s.crlb for _, s, _ in singles]
    if any(b is None for b in bounds):
        return
    infos = [np.linalg.pinv(b.cov) for b in bounds if b is not None]
    res.crlb = Bound.from_cov(symmetric(np.linalg.pinv(sum(infos))))
    noises = {d.id: s.noise for d, s, _ in singles}
    res.noise = {
        "model": next(iter(noises.values())).get("model"),
        **{key: {sid: n.get(key) for sid, n in noises.items()} for key in ("gyro_sigma", "gyro_bias")},
    }
    if res.identifiability is not None:
        res.identifiability.condition_full = res.crlb.condition


def _pool_with_slip(estimates: list[tuple[str, Estimate]], res: SessionResults) -> Estimate:
    """Sessions whose wheels slip: ml's own fits, each with its own slip, noise, marker, start poses and
    time offset, combined by their inverse covariances. A session's estimate with the slip in its
    model is independent of the others' and its covariance is honest, so this is the joint fit to
    first order; a white-noise joint fit with a sandwich of the sessions' covariances (what pools
    sessions without slip) took the white estimate's scatter for the slip model's and covered the
    truth 85-88 % of the time at a 95 % claim."""
    est = inverse_covariance_mean("ml", estimates)
    infos = [np.linalg.pinv(np.array(e.diagnostics.get("crlb_cov") or e.cov)) for _, e in estimates]
    res.crlb = Bound.from_cov(symmetric(np.linalg.pinv(sum(infos))))
    if res.identifiability is not None:
        res.identifiability.condition_full = res.crlb.condition
        res.identifiability.marker = all(e.marker is not None and e.marker.estimated for _, e in estimates)
    positions = all(e.diagnostics.get("model") == SLIP_MODEL_POSITIONS for _, e in estimates)
    est.diagnostics.update(
        model=SLIP_MODEL_POSITIONS if positions else SLIP_MODEL,
        slip_m_per_sqrt_m={sid: e.diagnostics.get("slip_m_per_sqrt_m") for sid, e in estimates},
        sigma_xy={sid: e.diagnostics.get("sigma_xy") for sid, e in estimates},
        sigma_theta={sid: e.diagnostics.get("sigma_theta") for sid, e in estimates},
        covariance="inverse of the summed information of the sessions' fits with slip",
        warnings=[],
    )
    res.noise = {k: est.diagnostics[k] for k in ("model", "sigma_xy", "sigma_theta", "slip_m_per_sqrt_m")}
    return est


def inverse_covariance_mean(name: str, estimates: list[tuple[str, Estimate]]) -> Estimate:
    """Independent estimates of the same parameters combined: (sum C^-1)^-1 sum C^-1 p, its covariance
    widened by the sessions' own disagreement where that is larger than their covariances claim.

    chi2 = sum (p_i - mean)^T C_i^-1 (p_i - mean) has 3 (n - 1) degrees of freedom when each C_i is
    right; a larger chi2 says the sessions scatter more than they claim (covariances estimated from
    100 s each, with the slip level among the unknowns, are a little short: 0.89-0.94 of the scatter
    on figure-8s with the marker off the axle), and the pooled covariance is scaled by chi2 / dof, as
    particle physics scales a world average by its Birge ratio. Never narrowed: a chi2 below its
    degrees of freedom is chance. Two and four sessions so pooled cover the truth 92-98 % (60 sets,
    docs/benchmarks.md); 84-96 % before.
    """
    for sid, e in estimates:
        if not np.all(np.isfinite(e.cov)):
            raise NotIdentifiable(
                f"session {sid}: {name} has no finite covariance, so it cannot be weighed against the "
                f"others; estimate {sid} alone to see why, and pool it once it has one"
            )
    infos = [np.linalg.pinv(e.cov) for _, e in estimates]
    cov = symmetric(np.linalg.pinv(sum(infos)))
    mean = cov @ sum(i @ e.params.as_array() for i, (_, e) in zip(infos, estimates, strict=True))
    dof = 3 * (len(estimates) - 1)
    gaps = [e.params.as_array() - mean for _, e in estimates]
    chi2 = float(sum(d @ i @ d for i, d in zip(infos, gaps, strict=True)))
    scale = max(1.0, chi2 / dof) if dof > 0 and math.isfinite(chi2) else 1.0
    cov = cov * scale
    diagnostics = {
        "pooled": "inverse-covariance weighted mean of the sessions' estimates",
        "sessions": {sid: e.params.as_dict() for sid, e in estimates},
        "consistency": {"chi2": chi2, "dof": dof, "scale": scale},
    }
    extra = {}
    markers = {sid: e.marker for sid, e in estimates if e.marker is not None}
    if markers:
        extra["marker"] = {sid: m.to_json() for sid, m in markers.items()}
    return Estimate(name, Params(*(float(v) for v in mean)), cov, diagnostics, extra)


def _marker_of(res: SessionResults, single: SessionResults, data: SessionData) -> ValidationMarker:
    """The session's marker pose as the pooled ml found it, else as its own estimate did (named as
    `labtool estimate` of that session alone names it), else as configured."""
    configured = session_marker(data)
    pooled = (res.estimates.get("ml") or Estimate("", Params(1, 1, 1), np.eye(3))).extra.get("marker") or {}
    m = pooled.get(data.id)
    if isinstance(m, dict) and m.get("estimated") and isinstance(m.get("correction"), dict):
        c = m["correction"]
        return ValidationMarker("ml", configured, (float(c["forward"]), float(c["left"]), float(c["yaw"])))
    return ValidationMarker.of_estimates(single.estimates, configured)


def _validate(singles: list[Single], res: SessionResults) -> None:
    """Each session's validation phase with the pooled parameters; the held-out errors of all together."""
    models = {name: e.params for name, e in res.estimates.items()}
    by_session: dict[str, dict[str, ValidationResult]] = {}
    markers: dict[str, ValidationMarker] = {}
    for data, single, _ in singles:
        if not data.has_phase("validation"):
            continue
        marker = _marker_of(res, single, data).of_session(data)
        try:
            by_session[data.id] = validate(data, models, marker=marker)
            markers[data.id] = marker
        except BadInput as exc:
            res.warnings.append(f"session {data.id}: no validation: {exc}")
    if not by_session:
        res.warnings.append("no session has a validation phase: the pooled estimate is not validated")
        return
    res.validation_by_session = by_session
    res.validation_marker_by_session = markers
    # Held out, all sessions together: each session's times after the previous one's, so that the
    # blocks of the error's noise estimate (`validation.mean_square_difference`) never straddle two.
    for name in ["nominal", *models]:
        parts, shift = [], 0.0
        for val in by_session.values():
            v = val[name]
            parts.append(ValidationResult(v.t - v.t[0] + shift, v.pos_err, v.heading_err, v.distance))
            shift += float(v.t[-1] - v.t[0]) + 60.0
        res.held_out[name] = ValidationResult.combine(parts)
