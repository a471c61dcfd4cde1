"""The parameters and the noise levels of the model with slip, by maximum likelihood.

The noise levels (camera position and heading, the wheels' slip, the sideways slip) maximise the
likelihood with the poses integrated out (`solver.TrackSystem.neg2_log_likelihood`): a random walk
and white noise leave different marks on the residuals — one grows with the distance rolled, the
other does not — so the data tell them apart, as a Kalman smoother's innovations would. At those
levels the radii, the wheelbase and the marker are fitted jointly with every pose (Gauss-Newton on
the pose graph), and the inverse of their profiled information is both their covariance and the
Cramér-Rao bound of this model at the estimated noise. The two are alternated until the parameters
stop moving (twice is usually enough: the noise levels hardly depend on parameters within their
uncertainty).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from labtool.estimation.slip.factors import (
    Linearised,
    Noise,
    Odometry,
    TrackData,
    linearise,
    odometry,
    track_data,
)
from labtool.estimation.slip.solver import FixedGeometry, TrackSystem, reduce
from labtool.estimation.stats import isin_sorted, symmetric
from labtool.estimation.tracks import Track
from labtool.estimation.trajectory import NO_MARKER, Marker, align_pose0, dead_reckon_grid, marker_point
from labtool.kinematics.params import Params

MIN_SLIP = 1e-14  # m^2 per m (1e-7 m per root metre): no slip at all, as far as any session can tell
START_SLIP = 1e-6  # (1 mm per root metre): where the search for the slip level starts
STEP_TOLERANCE = 0.01  # standard deviations: a step of the globals smaller than this ends the fit
MAX_ITER = 25
INNER_ITER = 10
INNER_TOLERANCE = 1e-3  # of -2 log-likelihood: the poses' fit for given noise levels has converged
ROUNDS = 3  # noise levels, then the parameters at them, at most this many times
NOISE_TOLERANCE = 0.01  # in log noise level: the search for the noise levels stops here
# An odometry-like source's drift per step (variances): where its search starts (0.3 mm, 0.03 degrees)
# and the least it can be (1e-7 m, 1e-7 rad: none).
START_DRIFT = (9e-8, 2.7e-7)
MIN_DRIFT = 1e-14


class SlipFitError(ValueError):
    """The model with slip could not be fitted (too few samples, a singular system)."""


class Refit:
    """One Gauss-Newton step of the model with slip from its fit to a subset of the samples, each run of
    them a stretch with its own chain of poses, the noise levels held: what cross-validation asks of
    ml on all but one time block, for a few factorisations instead of a new fit (as `ml.Refit` does
    for the white-noise model)."""

    def __init__(
        self, tracks: list[Track], poses: list[np.ndarray], fitted: tuple[Params, Marker, bool, Noise, float]
    ) -> None:
        self._tracks, self._poses, self._fitted = tracks, poses, fitted

    def on(self, times: np.ndarray) -> Params:
        params, marker, fit_marker, noise, delta = self._fitted
        known = np.sort(times)
        systems = []
        for track, poses in zip(self._tracks, self._poses, strict=True):
            member = isin_sorted(track.t, known)
            edges = np.flatnonzero(np.diff(np.concatenate(([0], member.astype(np.int8), [0]))))
            for i0, i1 in zip(edges[::2], edges[1::2], strict=True):
                if i1 - i0 < 3:
                    continue
                d = track_data(track.cut(slice(i0, i1)), delta)
                lin = linearise(d, odometry(d, params), poses[i0:i1], marker, noise)
                systems.append(TrackSystem.build(lin, marker=fit_marker))
        if not systems:
            raise ValueError("no stretch of three camera samples to refit on")
        dg, _ = reduce(systems).step()
        return Params(
            params.r_right + float(dg[0]), params.r_left + float(dg[1]), params.wheelbase + float(dg[2])
        )


@dataclass
class SlipFit:
    params: Params
    marker: Marker
    noise: Noise
    cov: np.ndarray  # inverse profiled information of (r_right, r_left, wheelbase[, marker])
    poses: list[np.ndarray]  # the fitted axle pose at every camera time of each track
    iterations: int
    neg2_log_likelihood: float
    neg2_log_likelihood_no_slip: float  # the same model with the wheels' slip at its floor
    n_poses: int
    refit: Refit | None = None

    @property
    def slip_evidence(self) -> float:
        """Twice the log-likelihood gained by letting the wheels slip (a chi-square with two degrees of
        freedom, on the boundary, where there is none)."""
        return self.neg2_log_likelihood_no_slip - self.neg2_log_likelihood


def start_poses(data: TrackData, params: Params, marker: Marker) -> np.ndarray:
    """The white-noise model's trajectory, laid on the camera: the start of the poses' fit. It
    satisfies every odometry factor, so the first steps are nearly linear (the camera's own poses,
    2 mm and 1.5 degrees apart from step to step, took several steps against the sideways floor)."""
    x, y, th = dead_reckon_grid(data.grid, params, (0.0, 0.0, 0.0))
    c = data.grid.cam
    x, y, th = x[c], y[c], th[c]
    x0, y0, th0 = align_pose0(*marker_point(x, y, th, marker), data.track)
    cs, sn = math.cos(th0), math.sin(th0)
    return np.column_stack([x0 + cs * x - sn * y, y0 + sn * x + cs * y, th0 + th])


def _poses_at(
    datas: list[TrackData], odos: list[Odometry], poses: list[np.ndarray], marker: Marker, noise: Noise
) -> tuple[float, list[np.ndarray], list[Linearised]]:
    """The poses' optimum with the globals held, by Gauss-Newton from `poses` until a step gains less
    than INNER_TOLERANCE; -2 log-likelihood there, and the factors linearised there.

    The sideways floor makes the heading of every step count, so one step from a point off the
    optimum is not enough: a search that compared likelihoods one step from the camera's own poses
    found a minimum where the camera's headings were exact and the wheels slipped by 2 %."""
    total, out, lins = 0.0, [], []
    for data, odo, p in zip(datas, odos, poses, strict=True):
        lin = linearise(data, odo, p, marker, noise)
        value = TrackSystem.build(lin, marker=None).neg2_log_likelihood()
        for _ in range(INNER_ITER):
            q = p + TrackSystem.build(lin, marker=None).pose_step()
            trial = linearise(data, odo, q, marker, noise)
            new = TrackSystem.build(trial, marker=None).neg2_log_likelihood()
            if not new < value:
                break
            p, lin, gained, value = q, trial, value - new, new
            if gained < INNER_TOLERANCE:
                break
        total += value
        out.append(p)
        lins.append(lin)
    return total, out, lins


def _noise_levels(
    odos: list[Odometry], lins: list[Linearised], start: Noise, drift: bool = False, heading: bool = True
) -> Noise:
    """The noise levels of maximum marginal likelihood (L-BFGS-B in their logarithms): the camera's
    and the wheels' slip.

    Each trial keeps the factors as linearised at the poses' optimum for the start and changes their
    weights only: the poses' optimum under the trial's weights is then one solve away, and the
    likelihood a smooth function of the noise levels. (The poses move by a fraction of the camera's
    noise between trials, which changes the rotations of millimetre steps by nothing that counts.)

    The sideways slip stays at its floor. A differential drive that does not skid has none, and the
    likelihood hardly tells a sideways random walk from the one that the heading's walk makes of the
    position: searched for, it wandered between the floor and twice the wheels' slip on data made
    without it (a robot that strafes is refused before any fit, `checks.lateral_motion`).

    With `drift` (an odometry-like pose source) the source's drift per step, each way and in heading,
    is searched too: a drift grows with the steps, the slip with the distance rolled, the white noise
    with neither, so the three leave different marks.

    Without `heading` (positions only) no factor has a heading row, the likelihood does not depend on
    sigma_theta, and it stays where it started."""
    lo = np.log([1e-7, 1e-6, MIN_SLIP] + ([MIN_DRIFT, MIN_DRIFT] if drift else []))
    hi = np.log([1.0, 1.0, 1e-2] + ([1e-4, 1e-2] if drift else []))
    u = [start.sigma_xy, start.sigma_theta, max(start.slip, MIN_SLIP)]
    u += [max(start.drift_xy, MIN_DRIFT), max(start.drift_theta, MIN_DRIFT)] if drift else []
    u0 = np.clip(np.log(u), lo, hi)
    free = np.ones(u0.size, dtype=bool)
    free[1] = heading

    def noise_of(u: np.ndarray) -> Noise:
        full = u0.copy()
        full[free] = u
        v = np.exp(full)
        if drift:
            return Noise(float(v[0]), float(v[1]), float(v[2]), MIN_SLIP, float(v[3]), float(v[4]))
        return Noise(float(v[0]), float(v[1]), float(v[2]), MIN_SLIP)

    frozen = [FixedGeometry(lin, odo) for odo, lin in zip(odos, lins, strict=True)]

    def cost(u: np.ndarray) -> float:
        noise = noise_of(u)
        return sum(f.neg2_log_likelihood(noise) for f in frozen)

    res = minimize(
        cost,
        u0[free],
        method="L-BFGS-B",
        bounds=list(zip(lo[free], hi[free], strict=True)),
        options={"eps": 1e-5, "ftol": 1e-10, "gtol": 1.0, "maxfun": 200},
    )
    return noise_of(res.x)


def _globals(params: Params, marker: Marker, fit_marker: bool, heading: bool = True) -> np.ndarray:
    """The global parameters as the solver orders them; a point's marker (no heading) has no yaw."""
    g = [params.r_right, params.r_left, params.wheelbase]
    return np.array(g + list(marker if heading else marker[:2]) if fit_marker else g, dtype=float)


def _fit_globals(
    datas: list[TrackData],
    poses: list[np.ndarray],
    params: Params,
    marker: Marker,
    fit_marker: bool,
    noise: Noise,
) -> tuple[Params, Marker, list[np.ndarray], np.ndarray, int]:
    """Gauss-Newton over the globals and every pose at fixed noise levels."""
    heading = all(d.heading for d in datas)
    it = 0
    S = np.eye(3)
    for it in range(1, MAX_ITER + 1):  # noqa: B007 - the count is reported
        odos = [odometry(d, params) for d in datas]
        systems = [
            TrackSystem.build(linearise(d, o, p, marker, noise), marker=fit_marker)
            for d, o, p in zip(datas, odos, poses, strict=True)
        ]
        red = reduce(systems)
        S = red.S
        dg, dps = red.step()
        poses = [p + dp for p, dp in zip(poses, dps, strict=True)]
        g = _globals(params, marker, fit_marker, heading) + dg
        params = Params(float(g[0]), float(g[1]), float(g[2]))
        if fit_marker:
            marker = (float(g[3]), float(g[4]), float(g[5]) if heading else 0.0)
        std = np.sqrt(np.clip(np.diag(np.linalg.pinv(S)), 1e-300, None))
        if np.all(np.abs(dg) <= STEP_TOLERANCE * std):
            break
    # The information at the optimum (the last step moved nothing that matters).
    odos = [odometry(d, params) for d in datas]
    systems = [
        TrackSystem.build(linearise(d, o, p, marker, noise), marker=fit_marker)
        for d, o, p in zip(datas, odos, poses, strict=True)
    ]
    return params, marker, poses, reduce(systems).S, it


def fit(
    tracks: list[Track],
    params: Params,
    marker: Marker,
    *,
    fit_marker: bool,
    sigma: tuple[float, float],
    delta: float = 0.0,
    drift: bool = False,
) -> SlipFit:
    """The model with slip from the white-noise fit's parameters, marker, noise and time offset; with
    `drift`, with an odometry-like source's drift too (`Noise.drift_xy`, `drift_theta`)."""
    datas = [track_data(t, delta) for t in tracks if len(t) >= 3]
    if not datas:
        raise SlipFitError("no track is long enough for the model with slip")
    heading = datas[0].heading
    if any(d.heading != heading for d in datas):
        raise SlipFitError("the model with slip needs every track with a heading, or every track without")
    if not heading:
        marker = (marker[0], marker[1], 0.0)  # a point has no yaw
    start = [start_poses(d, params, marker) for d in datas]
    white = Noise(sigma[0], sigma[1], MIN_SLIP, MIN_SLIP)
    iterations = 0
    try:
        odos = [odometry(d, params) for d in datas]
        # The white-noise fit is the optimum of the model without slip (its trajectory and its noise
        # levels): its likelihood there is the yardstick of the slip's evidence.
        neg2_white, _, _ = _poses_at(datas, odos, start, marker, white)
        noise, poses = (
            Noise(
                white.sigma_xy, white.sigma_theta, START_SLIP, MIN_SLIP, *(START_DRIFT if drift else (0, 0))
            ),
            start,
        )
        for _ in range(ROUNDS):
            _, poses, lins = _poses_at(datas, odos, poses, marker, noise)
            searched = _noise_levels(odos, lins, noise, drift, heading)
            moved = _log_change(searched, noise)
            noise = searched
            before = _globals(params, marker, fit_marker, heading)
            params, marker, poses, S, it = _fit_globals(datas, poses, params, marker, fit_marker, noise)
            iterations += it
            odos = [odometry(d, params) for d in datas]
            std = np.sqrt(np.clip(np.diag(np.linalg.pinv(S)), 1e-300, None))
            still = np.all(np.abs(_globals(params, marker, fit_marker, heading) - before) <= 0.1 * std)
            if still and moved < NOISE_TOLERANCE:
                break
        neg2, poses, _ = _poses_at(datas, odos, poses, marker, noise)
        cov = symmetric(np.linalg.inv(S))
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise SlipFitError(f"the model with slip could not be fitted ({exc})") from None
    if not np.all(np.isfinite(cov)) or not math.isfinite(neg2):
        raise SlipFitError("the model with slip could not be fitted (a singular system)")
    refit = Refit([d.track for d in datas], poses, (params, marker, fit_marker, noise, delta))
    n = sum(len(d) for d in datas)
    return SlipFit(params, marker, noise, cov, poses, iterations, neg2, neg2_white, n, refit)


def _log_change(a: Noise, b: Noise) -> float:
    """The largest change of a noise level, in its logarithm (the slip's counted from its floor up)."""
    pairs = ((a.sigma_xy, b.sigma_xy), (a.sigma_theta, b.sigma_theta), (a.slip, b.slip))
    pairs += ((a.drift_xy, b.drift_xy), (a.drift_theta, b.drift_theta))
    return max(abs(math.log(max(x, MIN_SLIP) / max(y, MIN_SLIP))) for x, y in pairs)


def bound(tracks: list[Track], params: Params, noise: Noise, marker: Marker | None = None) -> np.ndarray:
    """The Cramér-Rao bound of this model on (r_right, r_left, wheelbase) at `params` and `noise`;
    with `marker` (the camera's point off the axle, as ml fits it), of the model that estimates the
    marker's pose too. The information is that of the odometry's own trajectory laid on the camera
    (it depends on the headings and the wheel travel, not on where the slip took the robot). Tracks
    of positions without a heading give the bound of that model: x and y rows, a point's marker."""
    datas = [track_data(t) for t in tracks if len(t) >= 3]
    m = marker or NO_MARKER
    if datas and not datas[0].heading:
        m = (m[0], m[1], 0.0)  # a point has no yaw
    systems = []
    for d in datas:
        lin = linearise(d, odometry(d, params), start_poses(d, params, m), m, noise)
        systems.append(TrackSystem.build(lin, marker=marker is not None))
    return symmetric(np.linalg.inv(reduce(systems).S))[:3, :3]
