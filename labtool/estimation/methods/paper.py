"""Antonelli & Chiaverini 2007, Sect. 3.1: two linear least-squares steps on a dense trajectory.

Step 1 (eq. 8-13) regresses heading increments between successive camera
samples on wheel-angle increments and gives alpha_R, alpha_L exactly (no
discretisation). Step 2 (eq. 14-18) needs the path-length increment of each
interval, which a camera does not measure. Summing |dp| of N noisy positions
(sigma per axis) over a path of length L is biased upward by about
N^2 sigma^2 / L: each step of length L/N gains about sigma^2 / (L/N) (trap 1:
2.2 m on an 8 m path at N = 2000, sigma = 2 mm; +40 % on rL for a Khepera at
20 Hz); instead the *signed displacement projected on the heading* is used:

    (p[k+1] - p[k]) . (cos h_k, sin h_k) = rL u_k sinc(dtheta_k / 2),

where h_k is the mid-interval heading of the step-1 model (camera heading
averaged through the step-1 fit over ~10 s, so its noise does not shrink the projection),
u_k = (-alpha_R/alpha_L dphi_R + dphi_L)/2 and the sinc turns the chord of the
exact arc into its length. Pose noise enters linearly with zero mean, so the
estimate is unbiased at any sampling rate. Then eq. 19-21.

Step 2 reuses step-1 estimates (trap 2): the covariance carries step-1's
uncertainty through the numerical derivative of rL with respect to alpha.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from labtool.estimation.result import Estimate
from labtool.estimation.stats import (
    IncrementFit,
    fit_increments,
    lagged_instruments,
    moving_average,
    params_from_alphas,
    stack_step_covariance,
)
from labtool.estimation.tracks import Track, TrackSet
from labtool.estimation.trajectory import sinc_half

PATH_LENGTH_MEASURE = "signed camera displacement projected on the step-1 heading (no summed |dp|)"


def heading_increments(tracks: list[Track]) -> tuple[list[np.ndarray], list[np.ndarray]]:
    X = [np.column_stack([np.diff(t.phi_r), np.diff(t.phi_l)]) for t in tracks]
    y = [np.diff(t.theta) for t in tracks]
    return X, y


def step1(tracks: list[Track], lag: int) -> IncrementFit:
    """alpha_R, alpha_L from heading increments (eq. 12-13); lag > 0: instrumental variables."""
    X, y = heading_increments(tracks)
    return fit_increments(X, y, lag=lag)


HEADING_WINDOW = 201  # camera samples (about 10 s at 20 Hz) over which the step-1 heading offset is averaged


def model_heading(track: Track, alpha: np.ndarray) -> np.ndarray:
    """The step-1 heading at each camera sample: odometric turning plus a locally averaged offset.

    The offset (camera heading minus alpha . phi) is averaged over a sliding
    window rather than over the whole track: a small error in alpha times an
    hour of wheel rotation would otherwise tilt the heading of late samples,
    and with it every projected displacement.
    """
    turn = alpha[0] * track.phi_r + alpha[1] * track.phi_l
    offset = moving_average(track.theta - turn, min(HEADING_WINDOW, len(track)))
    return offset + turn


@dataclass
class Projection:
    """Per-track step-2 data: projected displacements and the regressor pieces."""

    y: np.ndarray  # (p[k+1]-p[k]) . (cos h, sin h)
    U: np.ndarray  # (n, 2) unit heading vectors
    sr: np.ndarray  # dphi_R * sinc(dtheta/2)
    sl: np.ndarray  # dphi_L * sinc(dtheta/2)


def project(track: Track, alpha: np.ndarray) -> Projection:
    h = model_heading(track, alpha)
    hm = 0.5 * (h[:-1] + h[1:])
    dth = np.diff(h)
    c, s = np.cos(hm), np.sin(hm)
    y = np.diff(track.x) * c + np.diff(track.y) * s
    sinc = sinc_half(0.5 * dth)
    return Projection(y, np.column_stack([c, s]), np.diff(track.phi_r) * sinc, np.diff(track.phi_l) * sinc)


def shared(trackset: TrackSet, lag: int) -> tuple[IncrementFit, list[Projection]]:
    """Step 1 and the projections on its heading, computed once per track set (paper and four_param)."""
    key = ("paper.step1", lag)
    if key not in trackset.cache:
        s1 = step1(trackset.tracks, lag)
        trackset.cache[key] = (s1, [project(t, s1.coef) for t in trackset.tracks])
    return trackset.cache[key]  # type: ignore[return-value]


def step2(
    tracks: list[Track], step1_fit: IncrementFit, lag: int, proj: list[Projection] | None = None
) -> tuple[IncrementFit, np.ndarray]:
    """rL (eq. 15-18) and its derivative with respect to (alpha_R, alpha_L).

    alpha enters the regressor through rho = -alpha_R/alpha_L, which scales
    the right wheel's share: d rL/d rho = -rL sum(z sr/2) / sum(z x) for the
    instrument z and regressor x. It also enters the heading on which the
    displacement is projected and the sinc, but only at second order (the
    projection is stationary at the true heading), so that part is left out.
    """
    alpha = step1_fit.coef
    proj = proj if proj is not None else [project(t, alpha) for t in tracks]
    rho = -alpha[0] / alpha[1]
    X = [(0.5 * (rho * p.sr + p.sl))[:, None] for p in proj]
    fit = fit_increments(X, [p.y for p in proj], [p.U for p in proj], lag=lag)
    rl = float(fit.coef[0])
    num = den = 0.0
    for x, p in zip(X, proj, strict=True):
        z = np.nan_to_num(lagged_instruments(x, lag))[:, 0]
        num += float(z @ (0.5 * p.sr))
        den += float(z @ x[:, 0])
    drho = -rl * num / den
    grad = drho * np.array([-1.0 / alpha[1], alpha[0] / alpha[1] ** 2])
    return fit, grad


def estimate(trackset: TrackSet, method: str = "paper", *, instruments: bool = True) -> Estimate:
    """The paper's two steps; `instruments=False` gives the plain least squares of the paper."""
    tracks = trackset.tracks
    lag = trackset.instrument_lag if instruments else 0
    s1, proj = shared(trackset, lag)
    s2, grad = step2(tracks, s1, lag, proj)
    ar, al = (float(v) for v in s1.coef)
    rl = float(s2.coef[0])
    cov3 = stack_step_covariance(s1.cov, grad, float(s2.cov[0, 0]))
    params, cov = params_from_alphas(ar, al, rl, cov3)
    diagnostics = {
        "n_poses": trackset.n_poses,
        "n_increments": trackset.n_increments,
        "tracks": len(tracks),
        "sigma_theta": s1.sigma,
        "sigma_xy": s2.sigma,
        "slip_theta": s1.slip,
        "slip_xy": s2.slip,
        "lag1_theta": s1.lag1,
        "lag1_xy": s2.lag1,
        "path_length_measure": PATH_LENGTH_MEASURE,
        "wheel_source": trackset.source,
        "instrument_lag": lag,
    }
    return Estimate(method, params, cov, diagnostics)
