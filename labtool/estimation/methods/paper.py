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

The marker's pose on the robot is linear too. A camera point (f, l) off the
axle and a heading yaw off the travel direction add, to each displacement
seen in the frame of the step-1 heading, R(-yaw) (2 sin(dtheta/2)) (-l, f),
and turn the chord by -yaw. So step 2 becomes two regressions on the same
two columns, the chord u sinc and g = 2 sin(dtheta/2): the displacement along
the heading gives rL cos(yaw) and m1, the one across it -rL sin(yaw) and m2,
and rL, yaw, f and l follow in closed form (`step2_marker`). Where the path
does not turn enough for that, paper assumes the configured marker and says so.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from labtool.estimation.identifiability import MARKER_OFFSET_STD, MARKER_YAW_STD
from labtool.estimation.result import Estimate, MarkerEstimate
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
    cross: np.ndarray  # (p[k+1]-p[k]) . (-sin h, cos h)
    half: np.ndarray  # dtheta/2 of the step-1 heading


def project(track: Track, alpha: np.ndarray) -> Projection:
    h = model_heading(track, alpha)
    hm = 0.5 * (h[:-1] + h[1:])
    half = 0.5 * np.diff(h)
    c, s = np.cos(hm), np.sin(hm)
    dx, dy = np.diff(track.x), np.diff(track.y)
    sinc = sinc_half(half)
    sr, sl = np.diff(track.phi_r) * sinc, np.diff(track.phi_l) * sinc
    return Projection(dx * c + dy * s, np.column_stack([c, s]), sr, sl, dy * c - dx * s, half)


def _alpha_moves(track: Track, p: Projection) -> tuple[np.ndarray, np.ndarray]:
    """How the step-1 heading at mid-interval and g = 2 sin(dtheta/2) move with (alpha_R, alpha_L):
    by phi less its moving average (the heading offset absorbs the rest); each (n, 2)."""
    size = min(HEADING_WINDOW, len(track))
    moved = [phi - moving_average(phi, size) for phi in (track.phi_r, track.phi_l)]
    dh = np.column_stack([0.5 * (m[:-1] + m[1:]) for m in moved])
    dg = np.cos(p.half)[:, None] * np.column_stack([np.diff(m) for m in moved])
    return dh, dg


def shared(trackset: TrackSet, lag: int) -> tuple[IncrementFit, list[Projection]]:
    """Step 1 and the projections on its heading, computed once per track set (paper and four_param)."""
    key = ("paper.step1", lag)
    if key not in trackset.cache:
        s1 = step1(trackset.increment_tracks, lag)
        trackset.cache[key] = (s1, [project(t, s1.coef) for t in trackset.increment_tracks])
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


@dataclass
class MarkerStep2:
    """Step 2 with the marker's pose: rL, its variance and alpha-gradient, and the marker correction."""

    rl: float
    var: float  # of rL from step 2's own noise
    grad: np.ndarray  # d rL / d(alpha_R, alpha_L)
    correction: tuple[float, float, float]  # forward, left, yaw of the camera's point off the axle
    cov: np.ndarray  # 3x3 of the correction, step 1's uncertainty included
    sigma: float
    fits: tuple[IncrementFit, IncrementFit]


def _coef_gradient(
    fit: IncrementFit, X: list[np.ndarray], dX: list[np.ndarray], dy: list[np.ndarray], Z: list[np.ndarray]
) -> np.ndarray:
    """d coef / d alpha (k x 2) of an instrumental-variables fit whose regressor X and response y move
    with alpha by dX (n, k, 2) and dy (n, 2), for the instruments Z (NaN: none); the instruments' own
    movement meets only the residuals, which average out."""
    Z = [np.nan_to_num(z) for z in Z]
    ZtX = sum(z.T @ x for z, x in zip(Z, X, strict=True))
    out = np.zeros((fit.coef.size, 2))
    for i in range(2):
        v = sum(z.T @ (d[:, i] - dx[:, :, i] @ fit.coef) for z, dx, d in zip(Z, dX, dy, strict=True))
        out[:, i] = np.linalg.solve(ZtX, v)
    return out


def step2_marker(
    tracks: list[Track], step1_fit: IncrementFit, lag: int, proj: list[Projection]
) -> MarkerStep2:
    """rL and the marker's pose from the displacements along and across the step-1 heading.

    Along: y = A u sinc + m1 g, across: c = B u sinc + m2 g, with A = rL cos(yaw),
    B = -rL sin(yaw) and (m1, m2) = R(-yaw) (-l, f); both are fitted like step 2 (instruments,
    the pose-noise covariance), and step 1's uncertainty enters through their alpha-gradients.
    """
    alpha = step1_fit.coef
    rho = -alpha[0] / alpha[1]
    drho = np.array([-1.0 / alpha[1], alpha[0] / alpha[1] ** 2])
    X = [np.column_stack([0.5 * (rho * p.sr + p.sl), 2.0 * np.sin(p.half)]) for p in proj]
    moves = [_alpha_moves(t, p) for t, p in zip(tracks, proj, strict=True)]
    # d X / d alpha: the chord through rho, g through the heading increments.
    dX = [np.stack([np.outer(0.5 * p.sr, drho), dg], axis=1) for p, (_, dg) in zip(proj, moves, strict=True)]
    Z = [lagged_instruments(x, lag) for x in X]
    along = fit_increments(X, [p.y for p in proj], [p.U for p in proj], lag=lag, instruments=Z)
    perp = [np.column_stack([-p.U[:, 1], p.U[:, 0]]) for p in proj]
    across = fit_increments(X, [p.cross for p in proj], perp, lag=lag, instruments=Z)
    # A heading error turns the along projection into the across one and back.
    dh = [m[0] for m in moves]
    g_along = _coef_gradient(along, X, dX, [p.cross[:, None] * d for p, d in zip(proj, dh, strict=True)], Z)
    g_across = _coef_gradient(across, X, dX, [-p.y[:, None] * d for p, d in zip(proj, dh, strict=True)], Z)
    (a, m1), (b, m2) = along.coef, across.coef
    rl = math.hypot(a, b)
    yaw = math.atan2(-b, a)
    cy, sy = math.cos(yaw), math.sin(yaw)
    forward = sy * m1 + cy * m2
    left = -(cy * m1 - sy * m2)
    # (rL, forward, left, yaw) against (A, m1, B, m2).
    dyaw = np.array([b / rl**2, 0.0, -a / rl**2, 0.0])
    J = np.array(
        [
            [a / rl, 0.0, b / rl, 0.0],
            [0.0, sy, 0.0, cy],
            [0.0, -cy, 0.0, sy],
            dyaw,
        ]
    )
    J[1] += -left * dyaw
    J[2] += forward * dyaw
    cov_fit = np.zeros((4, 4))
    cov_fit[:2, :2], cov_fit[2:, 2:] = along.cov, across.cov
    G = J @ np.vstack([g_along, g_across])  # (4, 2): d(rL, f, l, yaw)/d alpha
    cov = J @ cov_fit @ J.T + G @ step1_fit.cov @ G.T
    return MarkerStep2(
        rl,
        float((J @ cov_fit @ J.T)[0, 0]),
        G[0],
        (forward, left, yaw),
        cov[1:, 1:],
        math.hypot(along.sigma, across.sigma) / math.sqrt(2.0),
        (along, across),
    )


def _marker_identified(m: MarkerStep2) -> bool:
    std = np.sqrt(np.clip(np.diag(m.cov), 0.0, None))
    return bool(std[0] <= MARKER_OFFSET_STD and std[1] <= MARKER_OFFSET_STD and std[2] <= MARKER_YAW_STD)


def estimate(
    trackset: TrackSet, method: str = "paper", *, instruments: bool = True, marker: bool | None = None
) -> Estimate:
    """The paper's two steps; `instruments=False` gives the plain least squares of the paper.

    `marker`: fit the marker's pose in step 2 (None: where the data identify it).
    """
    tracks = trackset.increment_tracks
    lag = trackset.instrument_lag if instruments else 0
    s1, proj = shared(trackset, lag)
    ar, al = (float(v) for v in s1.coef)
    m = None
    if marker is not False:
        try:
            m = step2_marker(tracks, s1, lag, proj)
        except np.linalg.LinAlgError:
            m = None
        if m is not None and not (marker or _marker_identified(m)):
            m = None
    if m is not None:
        rl, var2, grad = m.rl, m.var, m.grad
        along = m.fits[0]
        sigma_xy, slip_xy, lag1_xy = m.sigma, along.slip, along.lag1
        mount = MarkerEstimate(trackset.marker, m.correction, m.cov, estimated=True)
    else:
        s2, grad = step2(tracks, s1, lag, proj)
        rl, var2 = float(s2.coef[0]), float(s2.cov[0, 0])
        sigma_xy, slip_xy, lag1_xy = s2.sigma, s2.slip, s2.lag1
        mount = MarkerEstimate(trackset.marker, note=_ASSUMED.format(trackset.marker.describe()))
    cov3 = stack_step_covariance(s1.cov, grad, var2)
    params, cov = params_from_alphas(ar, al, rl, cov3)
    diagnostics = {
        "n_poses": trackset.n_poses,
        "n_increments": trackset.n_increments,
        "tracks": len(tracks),
        "sigma_theta": s1.sigma,
        "sigma_xy": sigma_xy,
        "slip_theta": s1.slip,
        "slip_xy": slip_xy,
        "lag1_theta": s1.lag1,
        "lag1_xy": lag1_xy,
        "marker_fitted": mount.estimated,
        "path_length_measure": PATH_LENGTH_MEASURE,
        "wheel_source": trackset.source,
        "instrument_lag": lag,
    }
    return Estimate(method, params, cov, diagnostics, marker=mount)


_ASSUMED = (
    "the path does not turn enough to tell the marker's offset from the axle from the wheel radii: paper "
    "assumes the configured marker ({})"
)
