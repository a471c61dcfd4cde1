"""The robot's own gyro and a tape measure instead of a camera (docs/onboard.md).

The paper's step 1 needs heading increments only, and a gyro measures them: the yaw rate
integrated between two encoder readings is

    G_j = alpha_R dphi_R + alpha_L dphi_L + beta dt + e_j,

linear in (alpha_R, alpha_L) and in the gyro's constant bias beta, one more column. Its step 2
needs one metric length, which a tape-measured straight run gives: between two rests the axle
midpoint moved by D = b c(alpha), the chord of the dead-reckoned path with the wheelbase taken
out (the run need not be perfectly straight: the chord of its slight arc is what a tape
measures), linear in b once alpha is known. Several runs over-determine b.

Noise. The gyro's samples carry white noise of std `sigma` each (rad/s); integrated as the
piecewise-linear rate between samples (the trapezoid rule, exactly), an increment's noise is a
weighted sum of the samples around it and the increments' covariance is tridiagonal: only the
two samples around each knot are shared by its neighbours (knots are kept at least two gyro
periods apart). Each encoder reading is rounded to a tick (variance tick^2/12 per wheel), which
adds (alpha_R^2 + alpha_L^2) tick^2/12 at each knot, differenced: tridiagonal too. `sigma` is
unknown and found by maximum likelihood (the profile likelihood over it, a one-dimensional
search); the increments are then fitted by generalised least squares with a banded Cholesky, in
milliseconds for a session of minutes.

ml over both: the gyro increments and the distances are one Gaussian least-squares problem in
(alpha_R, alpha_L, b, beta), solved by Gauss-Newton (the distances carry a little information on
alpha through the chord's curvature); its covariance is the inverse Fisher information, which is
also the Cramer-Rao bound of this model at the estimate. With one run the fit is the two linear
steps exactly.

What the data cannot tell: the gyro's scale factor (1 + k) multiplies alpha and divides the
wheelbase found from the tape, so the wheelbase is only as good as the gyro's scale (the radii,
alpha b, barely move). Without a distance no length is known at all; without turning both ways
(or resting) the bias cannot be told from alpha. `identify` names what is missing.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from labtool.errors import NotIdentifiable
from labtool.estimation.identifiability import MIN_TURN_SHARE, Identifiability, assess
from labtool.estimation.result import Estimate
from labtool.estimation.stats import mad_sigma
from labtool.kinematics.params import Params
from labtool.session.data import Distance, ImuData
from labtool.session.distances import check_runs
from labtool.session.wheel_noise import ONE_ROUNDING as ROUNDING_VARIANCE

MODEL = "gyro white noise, encoder rounding and tape-measured runs"
SCALE_CAVEAT = (
    "the gyro's scale factor cannot be told from the wheelbase: the wheelbase is only as good as the "
    "gyro's scale (typically +-1-3 % unless calibrated on a turntable), while the radii barely depend on it"
)
GAP_PERIODS = 5.0  # a gyro gap longer than this many sample periods is not bridged
MIN_KNOT_SAMPLES = 2  # gyro samples between two knots at least: keeps the covariance tridiagonal
TURN_WARNING = math.radians(5.0)  # a measured run that turned more than this draws a warning
BIAS_INFLATION_LIMIT = 10.0  # the bias may triple alpha's std, no more
# An increment whose residual is this many robust stds of the gyro's noise beyond the largest error its
# encoders' rounding can make is a glitch (a wild sample within MAX_RATE): 6 sigma is 2e-9 a row of
# normal noise, so a clean session of an hour loses none.
WILD_Z = 6.0


class Wheels(Protocol):
    """The wheel angles the pipeline prepared (the estimation's `WheelAngles`)."""

    t: np.ndarray
    right: np.ndarray
    left: np.ndarray
    tick: float
    breaks: np.ndarray | None


# --------------------------------------------------------------------------- the increments


@dataclass
class Increments:
    """Gyro increments between encoder knots, with what their covariance is made of."""

    y: np.ndarray  # integrated gyro, rad
    d_right: np.ndarray  # wheel-angle increments, rad
    d_left: np.ndarray
    dt: np.ndarray  # s
    gyro_diag: np.ndarray  # covariance per unit sample variance: tridiagonal (diag, superdiag)
    gyro_super: np.ndarray
    rounded: np.ndarray  # 1 where the increment's two knots carry independent rounding errors
    chained: np.ndarray  # 1 where increment j and j+1 share a rounded knot (superdiag, length n-1)
    period: float  # median gyro sample period, s
    segments: int

    def __len__(self) -> int:
        return int(self.y.size)

    @property
    def columns(self) -> np.ndarray:
        return np.column_stack([self.d_right, self.d_left, self.dt])

    def subset(self, keep: np.ndarray) -> Increments:
        """The increments where `keep`, with their exact marginal covariance: a tridiagonal matrix
        without row j is still tridiagonal, rows j-1 and j+1 being uncorrelated in it."""
        # The kept rows' superdiagonal: each kept row's coupling to the next kept row (0 across a gap).
        idx = np.flatnonzero(keep)
        adjacent = np.diff(idx) == 1
        sup = np.where(adjacent, self.gyro_super[idx[:-1]], 0.0) if idx.size > 1 else np.zeros(0)
        chained = np.where(adjacent, self.chained[idx[:-1]], 0.0) if idx.size > 1 else np.zeros(0)
        return Increments(
            self.y[keep],
            self.d_right[keep],
            self.d_left[keep],
            self.dt[keep],
            self.gyro_diag[keep],
            sup,
            self.rounded[keep],
            chained,
            self.period,
            self.segments,
        )


def _hat_integral(tg: np.ndarray, i: np.ndarray, e: np.ndarray) -> np.ndarray:
    """The integral from tg[0] to e of sample i's hat function (piecewise-linear interpolation)."""
    m = tg.size
    lo = np.where(i > 0, tg[np.maximum(i - 1, 0)], tg[0])
    mid = tg[i]
    hi = np.where(i < m - 1, tg[np.minimum(i + 1, m - 1)], tg[-1])
    h_in, h_out = mid - lo, hi - mid
    rising = np.where(h_in > 0, (np.clip(e, lo, mid) - lo) ** 2 / (2.0 * np.where(h_in > 0, h_in, 1.0)), 0.0)
    u = np.clip(e, mid, hi) - mid
    falling = np.where(h_out > 0, u - u**2 / (2.0 * np.where(h_out > 0, h_out, 1.0)), 0.0)
    return np.where(e > lo, rising, 0.0) + np.where(e > mid, falling, 0.0)


def _segment_increments(
    tg: np.ndarray, rate: np.ndarray, te: np.ndarray, right: np.ndarray, left: np.ndarray
) -> tuple[np.ndarray, ...] | None:
    """Increments of one stretch the gyro covers without a gap; None with fewer than two knots."""
    inside = (te >= tg[0]) & (te <= tg[-1])
    te, right, left = te[inside], right[inside], left[inside]
    if te.size < 2:
        return None
    k = np.searchsorted(tg, te, side="right")  # tg[k-1] <= te < tg[k]
    knots = [0]
    for j in range(1, te.size):
        last = knots[-1]
        moved = right[j] != right[last] and left[j] != left[last]
        if moved and k[j] - k[last] >= MIN_KNOT_SAMPLES:
            knots.append(j)
    # The last reading closes the stretch: a rest at its end is gyro bias alone.
    end = te.size - 1
    if knots[-1] != end:
        if k[end] - k[knots[-1]] >= MIN_KNOT_SAMPLES:
            knots.append(end)
        elif len(knots) > 1:
            knots[-1] = end
    if len(knots) < 2:
        return None
    idx = np.asarray(knots)
    a, b = te[idx[:-1]], te[idx[1:]]
    ka, kb = k[idx[:-1]], k[idx[1:]]
    lo = np.maximum(ka - 1, 0)
    hi = np.minimum(kb, tg.size - 1)
    width = hi - lo + 1
    rows = np.repeat(np.arange(a.size), width)
    cols = np.concatenate([np.arange(s, s + w) for s, w in zip(lo, width, strict=True)])
    weights = _hat_integral(tg, cols, b[rows]) - _hat_integral(tg, cols, a[rows])
    y = np.bincount(rows, weights * rate[cols], minlength=a.size)
    diag = np.bincount(rows, weights**2, minlength=a.size)
    # Neighbours share the two samples around their common knot: the only off-diagonal terms.
    sup = np.zeros(max(a.size - 1, 0))
    for off in (0, 1):
        c = lo[1:] + off
        valid = c <= hi[:-1]
        w_here = _hat_integral(tg, c, b[:-1]) - _hat_integral(tg, c, a[:-1])
        w_next = _hat_integral(tg, c, b[1:]) - _hat_integral(tg, c, a[1:])
        sup += np.where(valid, w_here * w_next, 0.0)
    dr, dl = np.diff(right[idx]), np.diff(left[idx])
    still = (dr == 0) & (dl == 0)  # the closing rest: the same rounding at both knots
    rounded = (~still).astype(float)
    chained = (rounded[:-1] * rounded[1:]) if a.size > 1 else np.zeros(0)
    return y, dr, dl, b - a, diag, sup, rounded, chained


def gyro_increments(wheels: Wheels, imu: ImuData, spans: Sequence[tuple[float, float]]) -> Increments:
    """The gyro integrated between encoder knots in each span, never across its gaps or a glitch."""
    order = np.argsort(imu.t, kind="stable")
    tg_all, rate_all = imu.t[order], imu.yaw_rate[order]
    if tg_all.size < 3:
        return _empty_increments()
    steps = np.diff(tg_all)
    period = float(np.median(steps[steps > 0])) if np.any(steps > 0) else 0.0
    parts: list[tuple[np.ndarray, ...]] = []
    gap_after = np.flatnonzero(steps > GAP_PERIODS * period)
    edges = np.concatenate(([0], gap_after + 1, [tg_all.size]))
    brk = wheels.breaks
    for t0, t1 in _merged(spans):
        for g0, g1 in itertools.pairwise(edges):
            tg, rate = tg_all[g0:g1], rate_all[g0:g1]
            if tg.size < 3 or tg[-1] <= t0 or tg[0] >= t1:
                continue
            keep = (wheels.t >= max(t0, tg[0])) & (wheels.t <= min(t1, tg[-1]))
            where = np.flatnonzero(keep)
            # Encoder glitch breaks: the interval after a flagged reading is never bridged.
            cuts = [0]
            if brk is not None and where.size:
                cuts += [int(i) + 1 for i, j in enumerate(where[:-1]) if brk[j]]
            cuts.append(where.size)
            for c0, c1 in itertools.pairwise(cuts):
                sel = where[c0:c1]
                part = _segment_increments(tg, rate, wheels.t[sel], wheels.right[sel], wheels.left[sel])
                if part is not None:
                    parts.append(part)
    if not parts:
        return _empty_increments(period)
    cat = [np.concatenate([p[i] for p in parts]) for i in (0, 1, 2, 3, 4, 6)]
    sup, chained = [], []
    for n, p in enumerate(parts):
        sup.append(p[5])
        chained.append(p[7])
        if n < len(parts) - 1:  # stretches are independent of one another
            sup.append(np.zeros(1))
            chained.append(np.zeros(1))
    return Increments(
        cat[0],
        cat[1],
        cat[2],
        cat[3],
        cat[4],
        np.concatenate(sup),
        cat[5],
        np.concatenate(chained),
        period,
        len(parts),
    )


def screened(inc: Increments, nominal: Params, tick: float) -> tuple[Increments, int]:
    """The increments without the wild ones, and how many those were (the pose screen's rule, on the
    gyro: a MAD-based noise level that a few glitches do not move, docs/onboard.md).

    A lone gyro sample far off (a bit flipped on the link, below MAX_RATE) shifts the one or two
    increments around it by radians against a noise of milliradians; left in, it sets the
    likelihood's noise level (61 deg/s a sample from one row in 18705) and widens every interval.
    Residuals are of a weighted fit (weights of the gyro's own noise), refitted without the wild rows
    until none changes; an increment may differ by its encoders' rounding at most (a tick a wheel).
    """
    n = len(inc)
    if n < 4:
        return inc, 0
    X, y = inc.columns, inc.y
    scale = np.sqrt(np.maximum(inc.gyro_diag, 1e-300))
    rounding = (abs(nominal.alpha_right) + abs(nominal.alpha_left)) * tick
    wild = ~(np.isfinite(y) & np.isfinite(X).all(axis=1))
    for _ in range(5):
        keep = ~wild
        if keep.sum() <= X.shape[1]:
            return inc, 0
        w = 1.0 / scale[keep]
        try:
            z = np.linalg.lstsq(X[keep] * w[:, None], y[keep] * w, rcond=None)[0]
        except np.linalg.LinAlgError:
            return inc, 0
        r = np.where(wild, np.inf, y - X @ np.nan_to_num(z))
        u = r / scale
        sigma = mad_sigma(u[keep])
        new = ~(np.abs(r) <= WILD_Z * sigma * scale + rounding)
        if np.array_equal(new, wild):
            break
        wild = new
    # Then with the model's own variance of each increment (the gyro's noise and the rounding found by
    # the likelihood on what is left): where the rounding dominates a short increment, the bound above
    # hides a smaller glitch (3 rad/s in one sample got past it in 4 sessions of 100).
    for _ in range(3):
        sub = inc.subset(~wild)
        if len(sub) <= X.shape[1]:
            break
        alpha = (nominal.alpha_right, nominal.alpha_left)
        var, share = _noise_levels(sub, alpha, tick)
        z, _, _ = _gls(sub, _covariance(sub, var, alpha, tick, share))
        s2 = share * (alpha[0] ** 2 + alpha[1] ** 2) * ROUNDING_VARIANCE * tick**2
        spread = np.sqrt(np.maximum(var * inc.gyro_diag + 2.0 * s2 * inc.rounded, 1e-300))
        u = (y - X @ z) / spread
        new = ~(np.abs(u) <= WILD_Z * max(mad_sigma(u[~wild]), 1.0))
        if np.array_equal(new, wild):
            break
        wild = new
    dropped = int(wild.sum())
    return (inc.subset(~wild), dropped) if dropped else (inc, 0)


def _merged(spans: Sequence[tuple[float, float]]) -> list[tuple[float, float]]:
    """Phases that follow one another without a gap are one stretch for the gyro (a rest, the run, a path)."""
    out: list[tuple[float, float]] = []
    for t0, t1 in sorted(spans):
        if out and t0 <= out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], t1))
        else:
            out.append((t0, t1))
    return out


def _empty_increments(period: float = 0.0) -> Increments:
    e = np.zeros(0)
    return Increments(e, e, e, e, e, e, e, e, period, 0)


# --------------------------------------------------------------------------- the distances


@dataclass
class Run:
    """One tape-measured run: the wheel-angle increments along it, from rest to rest."""

    distance: Distance
    d_right: np.ndarray
    d_left: np.ndarray
    quantisation: float  # variance (rad^2 of wheel angle) of each end's rounding, per wheel

    def chord(self, alpha_r: float, alpha_l: float) -> float:
        """The axle midpoint's displacement over the run per metre of wheelbase: D = b c(alpha)."""
        dth = alpha_r * self.d_right + alpha_l * self.d_left
        theta = np.concatenate(([0.0], np.cumsum(dth)[:-1]))
        ds = 0.5 * (alpha_r * self.d_right - alpha_l * self.d_left)
        chord = ds * np.sinc(dth / (2.0 * np.pi))  # the exact arc's chord: ds sin(h)/h
        h = theta + 0.5 * dth
        return float(math.hypot(float(np.sum(chord * np.cos(h))), float(np.sum(chord * np.sin(h)))))

    def chord_gradient(self, alpha_r: float, alpha_l: float) -> np.ndarray:
        out = np.zeros(2)
        for i in range(2):
            step = 1e-6 * max(abs(alpha_r), abs(alpha_l))
            plus = [alpha_r, alpha_l]
            minus = [alpha_r, alpha_l]
            plus[i] += step
            minus[i] -= step
            out[i] = (self.chord(*plus) - self.chord(*minus)) / (2.0 * step)
        return out

    def variance(self, params: Params) -> float:
        """The tape's variance and the rounding of the wheel angles at the run's two ends."""
        rounding = 0.25 * (params.r_right**2 + params.r_left**2) * 2.0 * self.quantisation
        return self.distance.std**2 + rounding


def measured_runs(
    wheels: Wheels, distances: Sequence[Distance], nominal: Params
) -> tuple[list[Run], list[str]]:
    """Each distance as a `Run`, checked: inside the encoder data, at rest at both ends, moving between,
    no two over the same stretch (`distances.check_runs`).

    A run that breaks these is the user's input at fault (a BadInput naming it); one that turned
    draws a warning, since the tape then measures the axle midpoint's chord only if that is where
    it was marked.
    """
    runs, warnings = [], []
    t = wheels.t
    check_runs(t, wheels.right, wheels.left, [(_name(d, i), d) for i, d in enumerate(distances)], nominal)
    for i, d in enumerate(distances):
        name = _name(d, i)
        inside = (t > d.t0) & (t < d.t1)
        right = np.concatenate(
            ([np.interp(d.t0, t, wheels.right)], wheels.right[inside], [np.interp(d.t1, t, wheels.right)])
        )
        left = np.concatenate(
            ([np.interp(d.t0, t, wheels.left)], wheels.left[inside], [np.interp(d.t1, t, wheels.left)])
        )
        run = Run(d, np.diff(right), np.diff(left), ROUNDING_VARIANCE * wheels.tick**2)
        turned = abs(nominal.alpha_right * (right[-1] - right[0]) + nominal.alpha_left * (left[-1] - left[0]))
        if turned > TURN_WARNING:
            warnings.append(
                f"{name}: the robot turned {math.degrees(turned):.0f}° on the measured run; the tape's "
                "length is taken as the axle midpoint's straight-line displacement, so measure between "
                "marks of that point (or drive straighter)"
            )
        runs.append(run)
    return runs, warnings


def _name(d: Distance, i: int) -> str:
    where = "--distance" if d.source == "option" else f"distances[{i}]"
    return f"{where} {d.t0:g},{d.t1:g},{d.metres:g}"


# --------------------------------------------------------------------------- identifiability


def identify(inc: Increments, runs: Sequence[Run], nominal: Params) -> Identifiability:
    """What the gyro and the runs identify, in one sentence naming what is missing (exit 5)."""
    A = np.column_stack([inc.d_right, inc.d_left]) if len(inc) else np.empty((0, 2))
    ident = assess(A, nominal, what="gyro increments")
    warnings = [w for w in ident.warnings if "camera" not in w]
    if not ident.ok:
        message = ident.message.replace("pose increments", "gyro increments").replace(
            "check that the camera sees the marker and ",
            "check that the gyro's topic or column is right and ",
        )
        return Identifiability(ident.condition, False, message, motion=ident.motion)
    inflation = bias_inflation(inc)
    missing = []
    if not inflation <= BIAS_INFLATION_LIMIT:
        missing.append(
            f"the wheel speeds took too few distinct values to tell the gyro's bias from r_right/wheelbase "
            f"and r_left/wheelbase (fitting the bias multiplies their variance by {inflation:.0f}): turn "
            "both ways at varied speeds or stand still for a few seconds (e.g. the generic path with its "
            "measured run)"
        )
    left, right = ident.motion.get("turn_left", 0.0), ident.motion.get("turn_right", 0.0)
    if left + right > 0 and min(left, right) < MIN_TURN_SHARE * (left + right):
        way = "counter-clockwise" if left > right else "clockwise"
        warnings.append(
            f"the robot turned almost only {way}; turns both ways keep the gyro's bias apart from "
            "r_right/wheelbase and r_left/wheelbase (e.g. the generic or figure8 path)"
        )
    if not runs:
        missing.append(
            "no tape-measured distance was given, so the gyro fixes only r_right/wheelbase and "
            "r_left/wheelbase and no length (neither radius nor the wheelbase): drive a straight run "
            "between two rests, measure it and give --distance T0,T1,METRES[,STD]"
        )
    if missing:
        sentence = "; and ".join(missing)
        message = sentence[0].upper() + sentence[1:] + "."
        return Identifiability(ident.condition, False, message, motion=ident.motion)
    out = Identifiability(ident.condition, True, "", motion=ident.motion, warnings=warnings)
    out.motion["bias_inflation"] = inflation
    return out


def bias_inflation(inc: Increments) -> float:
    """How many times fitting the bias multiplies the variance of alpha_R or alpha_L (the variance
    inflation, weights 1/dt as the gyro's random walk has them): near 1 when the motion tells the
    bias apart (1.3 on the generic path, 2 without its rests), large when a mix of the wheel
    increments looks like a constant rate (two arcs at one pair of wheel speeds: 54)."""
    if len(inc) < 3:
        return math.inf
    X = inc.columns
    w = 1.0 / np.maximum(inc.dt, 1e-9)
    normal = (X * w[:, None]).T @ X
    try:
        full = np.linalg.inv(normal)
        part = np.linalg.inv(normal[:2, :2])
    except np.linalg.LinAlgError:
        return math.inf
    ratio = np.diag(full)[:2] / np.diag(part)
    return float(np.max(ratio)) if np.all(np.isfinite(ratio)) else math.inf


def session_identifiability(
    wheels: Wheels,
    imu: ImuData,
    spans: Sequence[tuple[float, float]],
    distances: Sequence[Distance],
    nominal: Params,
) -> Identifiability:
    """`identify` for a session (the pipeline's check before any fit); a bad distance is a BadInput."""
    runs, _ = measured_runs(wheels, distances, nominal)
    inc, _ = screened(gyro_increments(wheels, imu, spans), nominal, wheels.tick)
    return identify(inc, runs, nominal)


# --------------------------------------------------------------------------- the fit


@dataclass
class _Banded:
    """A tridiagonal covariance, factorised once: solves, and its log-determinant."""

    factor: np.ndarray

    @classmethod
    def of(cls, diag: np.ndarray, sup: np.ndarray) -> _Banded:
        from scipy.linalg import cholesky_banded  # scipy: on first use only (an estimate without a gyro
        # does not pay its import)

        ab = np.zeros((2, diag.size))
        ab[0, 1:] = sup
        ab[1] = diag
        return cls(cholesky_banded(ab, lower=False))

    def solve(self, b: np.ndarray) -> np.ndarray:
        from scipy.linalg import cho_solve_banded

        return cho_solve_banded((self.factor, False), b)

    @property
    def logdet(self) -> float:
        return 2.0 * float(np.sum(np.log(self.factor[1])))


def _covariance(
    inc: Increments, sample_var: float, alpha: tuple[float, float], tick: float, rounding: float = 1.0
) -> _Banded:
    """The increments' covariance: the gyro's white noise integrated, and each knot's rounding
    (`rounding` times the uniform tick^2/12 per wheel)."""
    s2 = rounding * (alpha[0] ** 2 + alpha[1] ** 2) * ROUNDING_VARIANCE * tick**2
    diag = sample_var * inc.gyro_diag + 2.0 * s2 * inc.rounded
    sup = sample_var * inc.gyro_super - s2 * inc.chained
    return _Banded.of(np.maximum(diag, 1e-300), sup)


def _gls(inc: Increments, cov: _Banded) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    X = inc.columns
    WX = cov.solve(X)
    normal = X.T @ WX
    z = np.linalg.solve(normal, WX.T @ inc.y)
    return z, normal, inc.y - X @ z


def _noise_levels(inc: Increments, alpha: tuple[float, float], tick: float) -> tuple[float, float]:
    """The gyro's per-sample variance, and the rounding's share of its uniform model, by maximum
    likelihood (the profile likelihood over the two, the fit's parameters profiled out).

    The rounding is found too, not assumed: the two wheels' roundings are correlated when they
    turn alike (on a straight line they are the same error, which the heading does not see), so
    the uniform tick^2/12 per wheel overstates it, by 13 % on the simulated generic path, and would
    be taken from the gyro's share. Without encoder ticks (integrated speeds) only the gyro's is.
    """
    from scipy.optimize import minimize, minimize_scalar  # scipy: on first use only

    rounds = tick > 0 and float(np.sum(inc.rounded)) > 0

    def minus_loglik(x: np.ndarray) -> float:
        cov = _covariance(inc, math.exp(x[0]), alpha, tick, math.exp(x[1]) if rounds else 0.0)
        _, _, r = _gls(inc, cov)
        return 0.5 * cov.logdet + 0.5 * float(r @ cov.solve(r))

    # Start: the gyro's share from the spread the uniform rounding leaves, else a tenth of it all.
    _, _, r = _gls(
        inc, _covariance(inc, 0.0, alpha, tick) if rounds else _Banded.of(inc.gyro_diag, inc.gyro_super)
    )
    rest = r**2 - (2.0 * (alpha[0] ** 2 + alpha[1] ** 2) * ROUNDING_VARIANCE * tick**2 if rounds else 0.0)
    guess = float(np.mean(np.maximum(rest, 0.1 * r**2) / np.maximum(inc.gyro_diag, 1e-30)))
    if not rounds:
        best = minimize_scalar(
            lambda v: minus_loglik(np.array([v, 0.0])),
            bounds=(math.log(guess) - 12.0, math.log(guess) + 4.0),
            method="bounded",
            options={"xatol": 1e-4},
        )
        return math.exp(float(best.x)), 0.0
    found = minimize(
        minus_loglik,
        np.array([math.log(max(guess, 1e-30)), 0.0]),
        method="Nelder-Mead",
        options={"xatol": 1e-4, "fatol": 1e-6},
    )
    return math.exp(float(found.x[0])), math.exp(float(found.x[1]))


@dataclass
class GyroFit:
    """The joint fit: (alpha_R, alpha_L, b, beta), its information, and what made it."""

    z: np.ndarray
    information: np.ndarray
    sample_var: float
    residual_rms: float
    runs: list[dict[str, Any]] = field(default_factory=list)
    rounding: float = 1.0  # the encoders' rounding as a share of the uniform tick^2/12 per wheel

    @property
    def params(self) -> Params:
        a_r, a_l, b, _ = self.z
        return Params(a_r * b, -a_l * b, b)

    @property
    def cov4(self) -> np.ndarray:
        return np.linalg.inv(self.information)

    def cov(self) -> np.ndarray:
        """Covariance of (r_right, r_left, wheelbase), from that of (alpha_R, alpha_L, b, beta)."""
        a_r, a_l, b, _ = self.z
        J = np.array([[b, 0.0, a_r, 0.0], [0.0, -b, -a_l, 0.0], [0.0, 0.0, 1.0, 0.0]])
        return J @ self.cov4 @ J.T


def fit(
    inc: Increments, runs: Sequence[Run], nominal: Params, tick: float, *, sample_var: float | None = None
) -> GyroFit:
    """Gauss-Newton on the gyro increments and the runs together; `sample_var` fixes the gyro's noise
    (a bound at a known noise level), else it is estimated."""
    alpha = (nominal.alpha_right, nominal.alpha_left)
    var, rounding = (sample_var, 1.0) if sample_var is not None else (0.0, 1.0)
    for _ in range(2):  # the rounding's share depends on alpha: once more at the estimate
        if sample_var is None:
            var, rounding = _noise_levels(inc, alpha, tick)
        cov = _covariance(inc, var, alpha, tick, rounding)
        z3, _, _ = _gls(inc, cov)
        alpha = (float(z3[0]), float(z3[1]))
    chords = [run.chord(*alpha) for run in runs]
    weights = [1.0 / run.variance(nominal) for run in runs]
    b = sum(w * c * run.distance.metres for w, c, run in zip(weights, chords, runs, strict=True)) / sum(
        w * c * c for w, c in zip(weights, chords, strict=True)
    )
    z = np.array([z3[0], z3[1], b, z3[2]])
    X = inc.columns
    W_X = cov.solve(X)
    for _ in range(8):
        params = Params(z[0] * z[2], -z[1] * z[2], z[2])
        # The gyro's rows (alpha_R, alpha_L, beta; nothing on b), then each run's.
        info = np.zeros((4, 4))
        grad = np.zeros(4)
        sel = [0, 1, 3]
        r_g = inc.y - X @ z[sel]
        info[np.ix_(sel, sel)] = X.T @ W_X
        grad[sel] = W_X.T @ r_g
        for run in runs:
            c = run.chord(z[0], z[1])
            g = np.zeros(4)
            g[:2] = z[2] * run.chord_gradient(z[0], z[1])
            g[2] = c
            w = 1.0 / run.variance(params)
            info += w * np.outer(g, g)
            grad += w * g * (run.distance.metres - z[2] * c)
        step = np.linalg.solve(info, grad)
        z = z + step
        if np.all(np.abs(step) <= 1e-12 * np.maximum(np.abs(z), 1e-12)):
            break
    params = Params(z[0] * z[2], -z[1] * z[2], z[2])
    r_g = inc.y - X @ z[[0, 1, 3]]
    records = [
        {
            **run.distance.record(),
            "source": run.distance.source,
            "fitted": float(z[2] * run.chord(z[0], z[1])),
            "residual": float(run.distance.metres - z[2] * run.chord(z[0], z[1])),
            "std_used": math.sqrt(run.variance(params)),
        }
        for run in runs
    ]
    rms = float(np.sqrt(np.mean(r_g**2))) if r_g.size else 0.0
    return GyroFit(z, info, float(var), rms, records, rounding)


# --------------------------------------------------------------------------- the method


def estimate(
    wheels: Wheels,
    imu: ImuData,
    spans: Sequence[tuple[float, float]],
    distances: Sequence[Distance],
    nominal: Params,
) -> Estimate:
    """r_right, r_left and the wheelbase from the gyro and the tape-measured runs, or NotIdentifiable
    (raised by the caller from `identify`) when they cannot give them."""
    inc, wild = screened(gyro_increments(wheels, imu, spans), nominal, wheels.tick)
    runs, warnings = measured_runs(wheels, distances, nominal)
    if wild:
        warnings.append(
            f"{wild} of {len(inc) + wild} gyro increments were wild (beyond {WILD_Z:g} robust stds of the "
            "gyro's noise: a glitch in imu.csv) and were left out of the fit; look at its samples there"
        )
    ident = identify(inc, runs, nominal)
    if not ident.ok:
        raise NotIdentifiable(ident.message)
    result = fit(inc, runs, nominal, wheels.tick)
    cov4 = result.cov4
    period = inc.period
    sigma = math.sqrt(result.sample_var)
    bias, bias_std = float(result.z[3]), math.sqrt(max(cov4[3, 3], 0.0))
    diagnostics: dict[str, Any] = {
        "model": MODEL,
        "alpha_right": float(result.z[0]),
        "alpha_left": float(result.z[1]),
        "gyro_bias": bias,
        "gyro_bias_std": bias_std,
        "gyro_sigma": sigma,  # rad/s per sample
        "gyro_period": period,
        "gyro_noise_density": sigma * math.sqrt(period),  # rad/s/sqrt(Hz)
        "increments": len(inc),
        "wild_increments": wild,
        "stretches": inc.segments,
        "residual_rms": result.residual_rms,
        "rounding_share": result.rounding,
        "distances": result.runs,
        "bias_inflation": ident.motion.get("bias_inflation"),
        "scale": SCALE_CAVEAT,
        "crlb_cov": result.cov().tolist(),
        "warnings": [*warnings, *ident.warnings, SCALE_CAVEAT],
    }
    extra = {"gyro": {"bias": bias, "bias_std": bias_std, "sigma": sigma, "period": period}}
    return Estimate("gyro", result.params, result.cov(), diagnostics, extra)


def bound(
    wheels: Wheels,
    imu: ImuData,
    spans: Sequence[tuple[float, float]],
    distances: Sequence[Distance],
    params: Params,
    sample_sigma: float,
    rounding: float = 1.0,
) -> np.ndarray:
    """The Cramer-Rao bound on (r_right, r_left, wheelbase) of this model for the session's own motion,
    at `params`, a gyro noise of `sample_sigma` rad/s per sample and the encoders' `rounding` (a share
    of the uniform tick^2/12 per wheel): the benchmark's yardstick."""
    inc = gyro_increments(wheels, imu, spans)
    runs, _ = measured_runs(wheels, distances, params)
    alpha = (params.alpha_right, params.alpha_left)
    cov = _covariance(inc, sample_sigma**2, alpha, wheels.tick, rounding)
    X = inc.columns
    info = np.zeros((4, 4))
    sel = [0, 1, 3]
    info[np.ix_(sel, sel)] = X.T @ cov.solve(X)
    for run in runs:
        g = np.zeros(4)
        g[:2] = params.wheelbase * run.chord_gradient(*alpha)
        g[2] = run.chord(*alpha)
        info += np.outer(g, g) / run.variance(params)
    z = np.array([alpha[0], alpha[1], params.wheelbase, 0.0])
    return GyroFit(z, info, sample_sigma**2, 0.0).cov()
