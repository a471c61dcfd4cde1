"""Maximum likelihood: the camera poses against the dead-reckoned trajectory, all parameters at once.

Joint nonlinear least squares over (r_right, r_left, wheelbase), the initial
pose of every track (nuisance) and, optionally, a camera-encoder time offset,
weighted by noise levels estimated from the residuals, started from `paper`
and from the other starts the caller gives (nominal, endpoints): the lowest
cost wins, and starts that end in different minima are reported. For white
pose noise and exact encoders this is the maximum-likelihood estimate, and it
reaches the Cramér-Rao bound (RMSE/CRLB 0.9-1.1 in the Monte Carlo of
docs/benchmarks.md).

The marker's pose on the robot (its forward and lateral offset from the axle
and its yaw) is fitted jointly, as Censi et al. (2013) calibrate the sensor
pose: three more global columns of the same Jacobian
(`labtool.estimation.trajectory`). They are fitted whenever the path turns
enough to identify them -- judged before the fit from the information of a
decimated model -- and otherwise left at the configured marker, with a
sentence that says so.

Robustness: a Huber loss at 3 sigma keeps the odd outlier (a reflection, a
slipping wheel) from pulling the fit; heading residuals are wrapped, so no
unwrapping decision enters the fit. When the residuals are still correlated a
second apart (a random walk in the wheels' travel: slip), the white-noise model
is the wrong one: the session is fitted again with the wheels' slip in the
likelihood (`labtool.estimation.slip`), its noise levels estimated from the
session, with a warning that says why. Positions without a heading (a UWB tag, a
total station) are refitted the same way, the pose factors then x and y only.

The rooms: `options` (what a caller asks), `robust` (the Huber loss, the residuals' noise and
correlation), `gauss_newton` (the white-noise fit, its covariance, refits), `starts` (which start,
and whether to fit the marker), `pooled` (several sessions in one fit); this module runs them in
order and writes the result. The model with slip is `labtool.estimation.slip`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from labtool.estimation.identifiability import SLIP_VISIBLE
from labtool.estimation.methods.ml.gauss_newton import (
    MAX_OFFSET,
    Refit,
    _apply,
    _batch_means_covariance,
    _fit,
    _offset_test,
)
from labtool.estimation.methods.ml.options import ROUNDING_WINDOW, MLOptions
from labtool.estimation.methods.ml.pooled import estimate_pooled
from labtool.estimation.methods.ml.robust import CORRELATED, LONG_RANGE, _correlation, _weights
from labtool.estimation.methods.ml.starts import _marker_choice, _start, start_at
from labtool.estimation.quantisation import encoder_covariance
from labtool.estimation.result import Estimate, MarkerEstimate, marker_cov
from labtool.estimation.stats import symmetric
from labtool.estimation.tracks import Track, TrackSet, windows
from labtool.estimation.trajectory import (
    NO_MARKER,
    Normal,
    TrackBlock,
    TrajectoryModel,
    normal_equations,
    unweighted,
)
from labtool.kinematics.marker import MarkerMount
from labtool.kinematics.params import Params
from labtool.session.wheel_noise import WheelNoise

__all__ = [
    "POSITIONS_MODEL",
    "ROUNDING_WINDOW",
    "MLOptions",
    "Refit",
    "estimate",
    "estimate_pooled",
    "start_at",
]

# `model` of a fit to positions without a heading (results.json `noise.model`): x and y residuals only.
POSITIONS_MODEL = "white position noise, no heading"


@dataclass
class _Fit:
    """Where the fit ended: the model, the parameter vector, noise levels, iterations, blocks at z."""

    model: TrajectoryModel
    z: np.ndarray
    sigma: tuple[float, float]
    iterations: int
    offset: dict[str, float | bool | None]
    blocks: list[TrackBlock] | None = None
    normal: Normal | None = None  # the weighted normal equations of `blocks`, once computed


def _time_offset(fit: _Fit, tracks: list, options: MLOptions) -> _Fit:
    """Is there a camera-encoder time offset? One Gauss-Newton step in it tells, for one Jacobian."""
    fit.offset = {"fitted": bool(options.time_offset), "value": 0.0, "std": None}
    if options.time_offset is not None:
        return fit
    if fit.blocks is None:
        fit.blocks = fit.model.blocks(fit.z, fit.sigma)
    fit.normal = normal_equations(fit.blocks, _weights(fit.blocks, options.robust))
    delta, delta_std = _offset_test(
        fit.model, fit.z, fit.sigma, fit.blocks, options.robust, normal=fit.normal
    )
    fit.offset.update(value=delta, std=delta_std)
    if abs(delta) > 3.0 * delta_std and abs(delta) > 0.002:
        model = TrajectoryModel(tracks, offset=True, max_offset=MAX_OFFSET, marker=fit.model.marker)
        params, _, _poses = fit.model.unpack(fit.z)
        marker = fit.model.marker_of(fit.z)
        z = model.pack(params, model.initial_poses(params, delta, marker), delta, marker)
        z, sigma, it, blocks = _fit(model, z, fit.sigma, options.robust, options.max_iter)
        fit.offset["fitted"] = True
        return _Fit(model, z, sigma, fit.iterations + it, fit.offset, blocks)
    return fit


def estimate(trackset: TrackSet, start: Estimate, options: MLOptions | None = None) -> Estimate:
    """The joint fit from `start` (and `options.starts`), with its covariance and the CRLB at the optimum."""
    options = options or MLOptions()
    robust = options.robust
    warnings: list[str] = []
    sigma = (
        max(float(start.diagnostics.get("sigma_xy") or 0.002), 1e-6),
        max(float(start.diagnostics.get("sigma_theta") or 0.02), 1e-5),
    )
    whole = trackset.tracks
    tracks = windows(whole, ROUNDING_WINDOW)
    if options.one_step:
        return _one_step(tracks, start, options, sigma)
    marker, note = _marker_choice(whole, start.params, sigma, options, trackset.marker)
    # Long tracks are fitted in their windows from the start: the probe's winner is a few of its
    # standard deviations from their optimum (`starts._start`), and a window's dead reckoning drifts
    # for two minutes, not an hour. A polish on the whole tracks first took an hour at 120 Hz 2.3 s
    # of its 3.4 and its peak memory (one 440 000-sample Jacobian with two dozen temporaries over
    # its grid); 30 windows' Jacobians are built in cache, five times faster per sample.
    offset = bool(options.time_offset)
    model = TrajectoryModel(tracks, offset=offset, max_offset=MAX_OFFSET if offset else 0.0, marker=marker)
    if not model.tracks:
        raise ValueError("no track is long enough for the joint fit")
    tried: list[dict[str, Any]] = []
    z, sigma, iterations, blocks = _start(model, whole, start, options, sigma, warnings, tried)
    if not options.covariance:
        params, _, _ = model.unpack(z)
        est = Estimate("ml", params, np.full((3, 3), np.nan), {"iterations": iterations, "starts": tried})
        est.marker = MarkerEstimate(trackset.marker, model.marker_of(z), estimated=marker, note=note)
        return est
    fit = _time_offset(_Fit(model, z, sigma, iterations, {}, blocks), tracks, options)
    est = _result(
        fit,
        robust,
        warnings,
        configured=trackset.marker,
        note=note,
        tick=trackset.tick,
        noise=trackset.wheel_noise,
    )
    if est.diagnostics["slip_like"] or trackset.pose_source.odometry_like:  # a drifting source: its model
        from labtool.estimation.slip.estimate import with_slip  # scipy: on first use only

        causes = _correlation_causes(sigma[0], _tick_travel(trackset.tick, est.params))
        est = with_slip(trackset, est, time_offset=options.time_offset, causes=causes)
    else:
        _slip_unseen(model.tracks, est)
    est.diagnostics["starts"] = tried or est.diagnostics.get("starts") or []
    return est


def _slip_unseen(tracks: list[Track], est: Estimate) -> None:
    """Say so when the session is too short for the residuals to show wheel slip.

    On a short track the fit absorbs a slip's random walk into the parameters and the start pose,
    and what is left looks white: simulated at 1-2 mm per root metre rolled, 30 s sessions hid the
    slip in 13 of 24 runs and 40-45 s ones in 11 of 36, each then 5-35 of its standard deviations
    off, while 60 s and 100 s sessions showed it in all 48 (docs/estimation.md). Nothing in such a
    session tells slip from none, so the operator is told what the interval assumes.
    """
    seconds = sum(float(t.t[-1] - t.t[0]) for t in tracks if len(t) > 1)
    if seconds < SLIP_VISIBLE:
        est.diagnostics["warnings"].append(
            f"ml's uncertainty assumes the wheels do not slip, and {seconds:.0f} s of camera poses is too "
            "short for its residuals to show slip (they show it from about a minute): where the wheels "
            "may slip, drive a minute or more"
        )


def _one_step(
    tracks: list[Track], start: Estimate, options: MLOptions, sigma: tuple[float, float]
) -> Estimate:
    """One Newton step from a consistent start (its marker too): as good as the optimum to first order."""
    started = start.marker is not None and start.marker.estimated
    marker = options.marker if options.marker is not None else started
    model = TrajectoryModel(tracks, marker=marker)
    if not model.tracks:
        raise ValueError("no track is long enough for the joint fit")
    m0 = start.marker.correction if (marker and started and start.marker is not None) else NO_MARKER
    z = model.pack(start.params, model.initial_poses(start.params, 0.0, m0), 0.0, m0)
    blocks = model.blocks(z, sigma)
    dg, dp = normal_equations(blocks, _weights(blocks, options.robust)).step()
    params, _, _ = model.unpack(_apply(model, z, dg, dp))
    return Estimate("ml", params, np.full((3, 3), np.nan), {"iterations": 1})


def _tick_travel(tick: float, params: Params) -> float:
    """One encoder count as metres of wheel travel."""
    return tick * 0.5 * (params.r_right + params.r_left)


def _correlation_causes(sigma_xy: float, tick: float) -> str:
    """What can correlate the residuals over a second, for the warning: slip or a camera error, and
    the encoders' own steps when the camera is finer than one tick of wheel travel (`tick`, m).

    A camera that precise (a rendered scene, a motion-capture system) sees each wheel angle's
    quantisation error, which changes only as the wheel turns on by a tick: the demo's simulated
    lab (0.06 mm poses, 0.08 mm ticks) showed lag-1 0.38 on a robot that did not slip.
    """
    causes = "wheel slip or a camera calibration error"
    if sigma_xy < tick:
        return (
            f"{causes}, or here more likely the encoders' ticks: the camera's {sigma_xy * 1000:.2f} mm "
            f"noise is finer than one tick of wheel travel, {tick * 1000:.2f} mm"
        )
    return causes


def _result(
    fit: _Fit,
    robust: bool,
    warnings: list[str],
    *,
    configured: MarkerMount | None = None,
    note: str = "",
    tick: float = 0.0,
    noise: WheelNoise | None = None,
) -> Estimate:
    """Covariance (the white-noise information's inverse plus what the encoders' rounding of `tick`
    radians and an integration's walk add, as `noise` says), CRLB and diagnostics at z."""
    model, z, sigma, iterations, offset_info = fit.model, fit.z, fit.sigma, fit.iterations, fit.offset
    blocks = fit.blocks if fit.blocks is not None else model.blocks(z, sigma)
    weights = _weights(blocks, robust)
    normal = fit.normal if fit.normal is not None else normal_equations(blocks, weights)
    white = symmetric(np.linalg.pinv(normal.S))
    cov_g = white
    noise = noise or WheelNoise()
    if tick > 0 or max(noise.walk_rate) > 0:
        # The encoders' rounding within each window: a few percent of the white-noise variance on a
        # 100 s session, a fifth of it on an hour's windows; and the walk of wheel angles integrated
        # from speeds, which on speeds sampled at their stamps can outgrow the white-noise variance
        # (`labtool.estimation.quantisation`).
        cov_g = white + encoder_covariance(
            model, z, sigma, tick, noise=noise, blocks=blocks, weights=weights, normal=normal
        )
    if model.offset:
        std = math.sqrt(max(cov_g[3, 3], 0.0))
        offset_info.update(value=float(z[3]), std=std)
        if offset_info["fitted"]:
            warnings.append(
                f"the camera timestamps lag the encoders by {z[3] * 1000:.0f} ms "
                f"(± {std * 1000:.1f} ms); ml corrects for it, but check the clock synchronisation"
            )
    # The Cramér-Rao bound at this estimate and noise: the same blocks without the Huber weights.
    crlb_all = np.linalg.pinv(unweighted(normal, blocks, weights).S)
    crlb = crlb_all[:3, :3]
    raw = model.raw_residuals(z)
    rho_xy, rho_th, far = _correlation(raw, sigma, model.tracks)
    serial = max(rho_xy, rho_th) > CORRELATED
    params, _, _ = model.unpack(z)
    # A camera finer than one count of wheel travel sees the counts' rounding, whose walk the
    # rounding covariance above carries: slip cannot be told from it, and the model with slip took it
    # for slip (0.35 mm per root metre on noise-free poses, the wheelbase 0.03 % off for 0.005 %).
    ticks = sigma[0] < _tick_travel(tick, params)
    # Positions come at a few hertz, a sample 0.2 s from the next at 5 Hz (a camera's 0.05 s at 20 Hz),
    # and 1 mm of slip per root metre under 2 mm of noise left a lag-1 of only 0.13-0.29 in 7 of 20
    # simulated 100 s sessions, each then 2-3 of its white std off; the 1 s correlation still showed
    # it (0.15-0.31), which white positions kept under 0.07 (60 sessions). So without a heading
    # the lag-1 need only pass LONG_RANGE too.
    near = CORRELATED if model.heading else LONG_RANGE
    if serial and (far <= LONG_RANGE or ticks):
        # Correlated over a few samples only (encoder quantisation against a very precise camera):
        # scores summed over 5 s blocks are independent, and widen the white-noise covariance.
        # The white-noise information is the sandwich's bread; the wider of it and the rounding's wins.
        sandwich = _batch_means_covariance(blocks, weights, normal, white)
        d = np.sqrt(np.maximum(np.diag(sandwich), np.diag(cov_g)) / np.diag(white))
        cov_g = white * np.outer(d, d)
        rho = max(rho_xy, rho_th)
        reach = "" if far <= LONG_RANGE else f" ({_correlation_causes(sigma[0], _tick_travel(tick, params))})"
        warnings.append(
            f"the ml residuals are serially correlated{reach or ' over a few samples'} (lag-1 {rho:.2f}): "
            "its uncertainty is widened from 5 s batch means"
        )
    cov = cov_g[:3, :3]
    ms = model.marker_slice
    marker = MarkerEstimate(
        configured or MarkerMount(),
        model.marker_of(z),
        marker_cov(cov_g[ms, ms]) if model.marker else None,
        marker_cov(crlb_all[ms, ms]) if model.marker else None,
        estimated=model.marker,
        note=note,
    )
    outliers = float(np.mean(np.concatenate(weights) < 1.0))
    heading = model.heading  # False: a positioning system's positions, no heading residual
    if outliers > 0.05:
        warnings.append(
            f"{outliers * 100:.0f} % of the camera samples are more than 3 sigma from the fitted trajectory; "
            "look for reflections, a lost marker or wheel slip"
        )
    # Sums of squares track by track: a stacked copy of an hour at 120 Hz's residuals is 10 MB.
    squares = np.sum([np.sum(r * r, axis=0) for r in raw], axis=0)
    samples = sum(r.shape[0] for r in raw)
    diagnostics = {
        "sigma_xy": sigma[0],
        "sigma_theta": sigma[1] if heading else None,
        "heading": heading,
        "iterations": iterations,
        "tracks": len(model.tracks),
        "n_poses": sum(len(t) for t in model.tracks),
        "outlier_fraction": outliers,
        "lag1_xy": rho_xy,
        "lag1_theta": rho_th,
        "serially_correlated": serial,
        "long_range_correlation": far,
        "slip_like": bool(max(rho_xy, rho_th) > near and far > LONG_RANGE and not ticks),
        "model": "white camera noise" if heading else POSITIONS_MODEL,
        "covariance": "inverse information",
        "residual_rms_xy": float(np.sqrt((squares[0] + squares[1]) / (2 * samples))),
        "residual_rms_theta": float(np.sqrt(squares[2] / samples)) if heading else None,
        "robust_loss": "huber" if robust else "none",
        "crlb_cov": symmetric(crlb).tolist(),
        "marker_fitted": model.marker,
        "warnings": warnings,
    }
    extra = {
        "sigma_xy": sigma[0],
        "sigma_theta": sigma[1] if heading else None,
        "time_offset": float(z[3]) if model.offset else 0.0,
        "time_offset_fitted": bool(offset_info["fitted"]),
        "time_offset_probe": offset_info["value"],
        "time_offset_std": offset_info["std"],
    }
    return Estimate("ml", params, symmetric(cov), diagnostics, extra, Refit(z, blocks, weights), marker)

