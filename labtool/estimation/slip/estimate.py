"""`ml` with wheel slip in its likelihood: the Estimate that replaces the white-noise fit's.

`labtool.estimation.methods.ml` fits the white-noise model first; when its residuals are
correlated a second apart (what a random walk in the wheels' travel makes of them), this refits
the session with the model with slip (`fit`), from the white fit's parameters, marker, noise and
time offset, and reports it: the parameters and marker of that model, its covariance (the inverse
of its information, which is also the Cramér-Rao bound of the model at the estimated noise), the
estimated slip, and the white fit's diagnostics beside them.

A camera-encoder time offset judged with white-noise errors is spurious under slip (slip looks like
a 10 ms lag): where the white fit fitted one and it was not asked for, the model with slip is fitted
with it and without it, and the offset stays only if the likelihood gains more than OFFSET_EVIDENCE.

Positions without a heading (`white.diagnostics["heading"]` false) are fitted by the same model with
x and y rows only (`labtool.estimation.slip.factors`): it has no heading noise, so sigma_theta is
reported null there, as the white-noise positions model reports it, and the marker is a point.
"""

from __future__ import annotations

import math
from typing import Any

from labtool.estimation.result import Estimate, MarkerEstimate, marker_cov
from labtool.estimation.slip import MODEL, MODEL_DRIFT, MODEL_POSITIONS
from labtool.estimation.slip.fit import SlipFit, SlipFitError, fit
from labtool.estimation.stats import symmetric
from labtool.estimation.tracks import TrackSet
from labtool.estimation.trajectory import NO_MARKER
from labtool.kinematics.marker import MarkerMount

OFFSET_EVIDENCE = 9.0  # twice the log-likelihood a time offset must gain (3 sigma for one parameter)


def with_slip(trackset: TrackSet, white: Estimate, *, time_offset: bool | None, causes: str) -> Estimate:
    """The model with slip fitted from the white-noise estimate `white`; `white` itself, with a warning
    that its uncertainty is optimistic, if the model cannot be fitted."""
    diag = white.diagnostics
    rho = max(float(diag["lag1_xy"]), float(diag["lag1_theta"]))
    said = f"the ml residuals are serially correlated (lag-1 {rho:.2f}: {causes})"
    fitted = white.marker is not None and white.marker.estimated
    marker = white.marker.correction if (fitted and white.marker is not None) else NO_MARKER
    heading = diag.get("heading", True) is not False
    # Without a heading no factor has a heading row: any sigma_theta stands in (its weight is nought).
    sigma = (float(diag["sigma_xy"]), float(diag["sigma_theta"]) if heading else 1.0)
    delta = float(white.extra.get("time_offset") or 0.0)
    offset_fitted = bool(white.extra.get("time_offset_fitted"))
    drift = trackset.pose_source.odometry_like  # its error is a drift: the model with it, always
    if drift:
        said = f"the {trackset.pose_source.noun} poses drift (odometry-like: their error is a random walk)"
    try:
        sf = fit(
            trackset.tracks, white.params, marker, fit_marker=fitted, sigma=sigma, delta=delta, drift=drift
        )
        if offset_fitted and time_offset is None:
            # Positions: from the white fit's noise (6 mm where 2 mm of noise and 2 mm per root metre of
            # slip were simulated) and its marker, fitted with the offset, the latent headings let the
            # fit without it find a slip of 42 mm/sqrt(m) and the point 77 mm off (seed 74 of
            # bench/onboard.py's positions at 2 mm/sqrt(m)), 1100 of -2 log-likelihood above its
            # optimum; from the noise the fit with the offset found, it reaches that optimum.
            start = sigma if heading else (sf.noise.sigma_xy, sigma[1])
            without = fit(trackset.tracks, white.params, marker, fit_marker=fitted, sigma=start, drift=drift)
            if sf.neg2_log_likelihood - without.neg2_log_likelihood > -OFFSET_EVIDENCE:
                sf, delta, offset_fitted = without, 0.0, False
    except SlipFitError:
        diag["warnings"].append(
            f"{said}: the model with slip could not be fitted, and ml's white-noise uncertainty is optimistic"
        )
        return white
    return _estimate(white, sf, trackset.marker, said, delta, offset_fitted, rho, heading)


def _estimate(
    white: Estimate,
    sf: SlipFit,
    configured: MarkerMount,
    said: str,
    delta: float,
    offset_fitted: bool,
    rho: float,
    heading: bool = True,
) -> Estimate:
    cov = symmetric(sf.cov)
    fitted = cov.shape[0] > 3  # the marker's three columns, or a point's two (positions only)
    note = white.marker.note if white.marker is not None else ""
    marker = MarkerEstimate(
        configured,
        sf.marker,
        marker_cov(cov[3:, 3:]) if fitted else None,
        marker_cov(cov[3:, 3:]) if fitted else None,
        estimated=fitted,
        note=note,
    )
    slip = sf.noise.slip_m_per_sqrt_m
    lag = "the camera timestamps lag"
    warnings = [w for w in white.diagnostics["warnings"] if offset_fitted or not w.startswith(lag)]
    warnings.append(
        f"{said}: ml was refitted with the wheels' slip in its model ({slip * 1000:.2f} mm per root metre "
        "rolled, estimated from the session), and its uncertainty is that model's"
    )
    drift = sf.noise.drift_xy > 0 or sf.noise.drift_theta > 0
    if drift:  # the source's drift per step, beside the slip (an odometry-like pose source)
        warnings.append(
            f"ml's model has the pose source's drift: {math.sqrt(sf.noise.drift_xy) * 1000:.2f} mm and "
            f"{math.degrees(math.sqrt(sf.noise.drift_theta)):.3f} degrees per pose (estimated)"
        )
    diagnostics: dict[str, Any] = {
        **white.diagnostics,
        "model": MODEL_DRIFT if drift else (MODEL if heading else MODEL_POSITIONS),
        "covariance": "inverse information of the model with slip",
        "sigma_xy": sf.noise.sigma_xy,
        "sigma_theta": sf.noise.sigma_theta if heading else None,
        "slip_m_per_sqrt_m": slip,
        "slip_evidence": sf.slip_evidence,
        **(
            {"drift_xy": math.sqrt(sf.noise.drift_xy), "drift_theta": math.sqrt(sf.noise.drift_theta)}
            if drift
            else {}
        ),
        "iterations": int(white.diagnostics.get("iterations") or 0) + sf.iterations,
        "serially_correlated": True,
        "whole_track_lag1": rho,
        "white_noise_params": white.params.as_dict(),
        "white_noise_std": dict(zip(("r_right", "r_left", "wheelbase"), white.std.tolist(), strict=True)),
        "crlb_cov": cov[:3, :3].tolist(),
        "warnings": warnings,
    }
    extra = {
        **white.extra,
        "sigma_xy": sf.noise.sigma_xy,
        "sigma_theta": sf.noise.sigma_theta if heading else None,
        "slip_m_per_sqrt_m": slip,
        "time_offset": delta,
        "time_offset_fitted": offset_fitted,
    }
    return Estimate("ml", sf.params, cov[:3, :3], diagnostics, extra, sf.refit, marker)
