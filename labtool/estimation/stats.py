"""Least squares on increments of noisy poses, with a covariance that is right about the noise.

The paper regresses *increments* (heading and path-length changes between
successive camera samples) on wheel-angle increments. The camera noise is on
the poses, so the increment noise is the difference of two pose noises:
successive residuals are correlated (-1/2 at lag one). White-noise standard
errors are then wrong by a large factor (trap 5 of the notes), and a generic
HAC estimator is worse: the variance is a tiny difference of large terms.
Here the covariance is computed from the structure itself -- the estimator is
a known linear function of the pose noises -- with the pose-noise level taken
from the residuals. A second, white increment-noise term (wheel slip) is
added only when the residuals show it beyond doubt.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from labtool.kinematics.params import Params

Z95 = 1.959963984540054  # two-sided 95 % normal quantile
MEDIAN_CHUNK = 1 << 12  # windows per partition in `moving_median` (larger ones cost RSS: see there)


@dataclass
class IncrementFit:
    """Coefficients of a linear fit on increments, their covariance and the noise found."""

    coef: np.ndarray
    cov: np.ndarray
    sigma: float  # std of the pose noise per axis (heading rad, or position m)
    slip: float  # std of an additional white increment noise; 0 unless significant
    lag1: float  # lag-1 autocorrelation of the increment residuals (-0.5 for white pose noise)
    residuals: list[np.ndarray] = field(default_factory=list)
    n: int = 0


def _slip_component(res: Sequence[np.ndarray], gamma0: float, gamma1: float) -> float:
    """Variance of a white increment noise beyond differenced pose noise, or 0 if not significant."""
    s = gamma0 + 2.0 * gamma1
    if s <= 0:
        return 0.0
    g = np.concatenate([e[:-1] ** 2 + 2.0 * e[:-1] * e[1:] for e in res if e.size > 1])
    block = 50
    nb = g.size // block
    if nb < 4:
        return 0.0
    means = g[: nb * block].reshape(nb, block).mean(axis=1)
    se = float(np.std(means, ddof=1) / np.sqrt(nb))
    if s > 3.0 * se and s > 0.05 * gamma0:
        return float(s)
    return 0.0


def lagged_instruments(X: np.ndarray, lag: int) -> np.ndarray:
    """Mean of the regressor rows `lag` before and after each row (one side at the ends); NaN if neither.

    Computed on slices, not masks (paper, rls and every cross-validation fold call it on an hour of
    rows): the sum starts from 0.0 as a running total would, so a -0.0 comes out as +0.0.
    """
    if lag <= 0:
        return X.astype(float)
    X = np.asarray(X, dtype=float)
    n = X.shape[0]
    Z = np.full_like(X, np.nan)
    both_from, both_to = lag, n - lag  # rows with a neighbour on each side
    if both_to > both_from:
        Z[both_from:both_to] = (X[: n - 2 * lag] + 0.0 + X[2 * lag :]) / 2.0
    after = min(lag, n - lag)  # rows [0, after) have only the one after
    if after > 0:
        Z[:after] = X[lag : lag + after] + 0.0
    before = max(lag, n - lag)  # rows [before, n) have only the one before
    if before < n:
        Z[before:] = X[before - lag : n - lag] + 0.0
    return Z


def fit_increments(
    X: Sequence[np.ndarray],
    y: Sequence[np.ndarray],
    U: Sequence[np.ndarray] | None = None,
    *,
    lag: int = 0,
    instruments: Sequence[np.ndarray] | None = None,
) -> IncrementFit:
    """Least squares of stacked increments y ~ X coef, tracks kept apart for the noise model.

    X[i] is (n_i, k), y[i] (n_i,). U[i] (n_i, d) are the unit vectors on which
    each increment projects the pose noise (the heading direction for a
    projected displacement); None for a scalar pose quantity such as heading.

    With lag > 0 the regressors of the rows `lag` before and after serve as
    instruments (instrumental variables): the wheel-angle increments carry
    encoder quantisation error, and least squares on them is biased toward
    zero (errors in variables; -0.02 % to -0.2 % on a Khepera's alphas at 600
    ticks/rev, depending on the sampling). Rows that far apart share no
    encoder reading, so their errors are independent while the motion, which
    is smooth, keeps them strongly correlated with the regressor.
    """
    # `instruments`: lagged_instruments(X, lag), when the caller fits several responses on one X.
    Zs = list(instruments) if instruments is not None else [lagged_instruments(Xi, lag) for Xi in X]
    # A row without an instrument (NaN: no neighbour `lag` away) is a row of zeros: it adds nothing to
    # Z'X or Z'y, as if dropped, without copying every array to drop it.
    Zs = [np.nan_to_num(Zi) for Zi in Zs]
    Xs = np.vstack(X)
    Zst = np.vstack(Zs)
    ys = np.concatenate(y)
    k = Xs.shape[1]
    ZtX = Zst.T @ Xs
    coef = np.linalg.solve(ZtX, Zst.T @ ys)
    res = [yi - Xi @ coef for Xi, yi in zip(X, y, strict=True)]
    n = int(sum(e.size for e in res))
    gamma0 = float(sum(float(e @ e) for e in res) / n)
    pairs = sum(max(e.size - 1, 0) for e in res)
    gamma1 = float(sum(float(e[:-1] @ e[1:]) for e in res if e.size > 1) / max(pairs, 1))
    slip = _slip_component(res, gamma0, gamma1)
    sigma2 = max(-gamma1, 0.0) if slip > 0 else 0.5 * gamma0
    meat = np.zeros((k, k))
    for i, Zi in enumerate(Zs):
        for Ud in [None] if U is None else U[i].T:
            W = Zi if Ud is None else Zi * Ud[:, None]
            C = np.diff(W, axis=0, prepend=0.0, append=0.0)  # noise of pose j: W[j-1] - W[j]
            meat += C.T @ C
    P = np.linalg.inv(ZtX)
    cov = P @ (sigma2 * meat + slip * (Zst.T @ Zst)) @ P.T
    lag1 = gamma1 / gamma0 if gamma0 > 0 else 0.0
    return IncrementFit(
        coef, symmetric(cov), float(np.sqrt(sigma2)), float(np.sqrt(slip)), float(lag1), res, n
    )


def params_from_alphas(
    alpha_right: float, alpha_left: float, r_left: float, cov: np.ndarray
) -> tuple[Params, np.ndarray]:
    """Paper eq. 19-21 with the covariance of (alpha_R, alpha_L, r_L) carried to (r_R, r_L, b)."""
    params = Params.from_alphas(alpha_right, alpha_left, r_left)
    ar, al, rl = alpha_right, alpha_left, r_left
    J = np.array(
        [
            [-rl / al, ar * rl / al**2, -ar / al],
            [0.0, 0.0, 1.0],
            [0.0, rl / al**2, -1.0 / al],
        ]
    )
    return params, J @ cov @ J.T


def stack_step_covariance(cov1: np.ndarray, gradient: np.ndarray, var2: float) -> np.ndarray:
    """Covariance of (a1, a2, r) when r = h(a) + e: step 2 carries step 1's uncertainty (trap 2)."""
    g = np.asarray(gradient, dtype=float).reshape(1, 2)
    out = np.zeros((3, 3))
    out[:2, :2] = cov1
    out[:2, 2] = (cov1 @ g.T).ravel()
    out[2, :2] = out[:2, 2]
    out[2, 2] = float((g @ cov1 @ g.T)[0, 0]) + var2
    return out


def symmetric(c: np.ndarray) -> np.ndarray:
    return 0.5 * (c + c.T)


def ew_sum(x: np.ndarray, lam: float) -> np.ndarray:
    """s[k] = lam s[k-1] + x[k] along axis 0, vectorised (scipy.signal.lfilter costs a second to import).

    Within blocks short enough that lam^-n stays finite, s[k] = lam^k (c + sum_{i<=k} lam^-i x[i]);
    the terms of the sum grow toward the newest, so no precision is lost to cancellation. The sums
    run along contiguous memory, in place in one copy of `x`: down the columns of a row-major table
    they stride, three times slower. A caller with several columns hands them column-major
    (`np.array(rows).T`), so that even the copy is a plain one. A caller with many rows sums them
    in chunks (`EwSum`): rls's tables of an hour of increments were most of its memory.
    """
    return EwSum(lam)(x)


class EwSum:
    """`ew_sum` of rows that come in chunks: call it on each chunk in turn.

    The numbers are ew_sum's of all the rows at once, bit for bit, however they are cut: a block of
    lam^-i runs on across the cuts, its partial sum carried, rather than restarting at each (a
    restart rounds differently, and rls takes small differences of these sums). The chunks' rows
    must have the same columns.
    """

    def __init__(self, lam: float) -> None:
        self.lam = lam
        self._log_lam = math.log(lam) if lam < 1.0 else 0.0
        self._block = max(1, int(500.0 / -self._log_lam)) if lam < 1.0 else sys.maxsize
        self._carry: np.ndarray | float = 0.0  # the sums before the current block, (columns, 1)
        self._partial: np.ndarray | float = 0.0  # sum of lam^-i x[i] over the block's rows so far
        self._done = 0  # rows of the current block summed

    def __call__(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        n = x.shape[0]
        if n == 0:
            return np.empty_like(x)
        lam = self.lam
        out = np.array(x.reshape(n, -1).T, order="C")  # (columns, n)
        start = 0
        while start < n:
            stop = min(start + self._block - self._done, n)
            part = out[:, start:stop]
            if lam < 1.0:  # lam^-i, i counted from the block's start
                grow = np.exp(np.arange(self._done, self._done + stop - start, dtype=float) * -self._log_lam)
                part *= grow
            if self._done:
                part[:, :1] += self._partial  # as the block's cumsum would have it
            np.cumsum(part, axis=1, out=part)
            self._partial = part[:, -1:].copy()
            self._done += stop - start
            if lam < 1.0:
                part += lam * self._carry
                part *= 1.0 / grow  # lam^i
                if self._done == self._block:
                    self._carry, self._partial, self._done = part[:, -1:].copy(), 0.0, 0
            start = stop
        return out.T.reshape(x.shape)


def median(x: np.ndarray, axis: int | None = None) -> np.ndarray:
    """np.median's number -- the middle element, or the mean of the middle two, NaN where a NaN was --
    six times faster on an hour of residuals, and without numpy.ma, which np.median's NaN check
    imports (7 ms of a command's start-up).

    np.median partitions at both middle positions (and the last, for the NaN check), which numpy
    does far more slowly than at one: here one partition at the upper middle, whose lower half's
    largest element is the lower middle; a NaN sorts into the upper half.
    """
    a = np.asarray(x)
    if axis is None:
        a, axis = a.ravel(), 0
    n = a.shape[axis]
    if n == 0 or not np.issubdtype(a.dtype, np.floating):
        return np.median(a, axis=axis)
    k = n // 2
    part = np.moveaxis(np.partition(a, k, axis=axis), axis, 0)
    nan = np.isnan(part[k:]).any(axis=0)
    # The mean of the middle two as np.median takes it; of one, its sum starts from 0.0 as np.mean's does.
    mid = part[k] + 0.0 if n % 2 else np.mean(np.stack([part[:k].max(axis=0), part[k]]), axis=0)
    if mid.ndim == 0:
        return np.float64(np.nan) if nan else mid
    return np.where(nan, np.nan, mid)


def mad_sigma(v: np.ndarray) -> float:
    """The standard deviation of normal noise from the median absolute value (1.4826 MAD about 0):
    a few wild samples do not move it. 0 for no samples."""
    return 1.4826 * float(median(np.abs(v))) if np.size(v) else 0.0


def moving_average(x: np.ndarray, size: int) -> np.ndarray:
    """Centred moving average of odd `size`, the edges repeating the end values (as 'nearest')."""
    size = max(1, size | 1)
    half = size // 2
    padded = np.concatenate((np.full(half, x[0]), x, np.full(half, x[-1])))
    c = np.concatenate(([0.0], np.cumsum(padded)))
    return (c[size:] - c[:-size]) / size


def moving_median(x: np.ndarray, size: int, *, edges: str = "nearest") -> np.ndarray:
    """Centred running median of odd `size`; `edges` says what stands beyond the ends.

    Partitioning copies of the windows is several times faster than np.median on them.

    "nearest" repeats the end values. Repeated, an end value is more than half of its own window,
    so the median there is that value whatever it is: a reference for telling a wild end sample
    from the rest must not be made so (the first pose of a session, thrown 0.42 m, went into
    paper's fit and took 4 % off every parameter). The other two leave the end sample out:
    "mirror" reflects the samples next to it (x[-j] = x[j]: for a level that varies slowly, and
    noise no larger than the samples'), "trend" continues the straight line through them (x[-j] =
    2 x[1] - x[2 + j]: for a trend, at the price of noisier edges).
    """
    size = max(1, size | 1)
    half = size // 2
    if x.size == 0 or size == 1:
        return np.array(x, dtype=float)
    if edges == "trend" and x.size >= half + 4:
        left = 2.0 * x[1] - x[half + 2 : 2 : -1]  # x[-half] ... x[-1]
        right = 2.0 * x[-2] - x[-4 : -half - 4 : -1]  # x[n] ... x[n + half - 1]
        padded = np.concatenate((left, x, right))
    elif edges == "mirror" and x.size > half + 1:
        padded = np.concatenate((x[half:0:-1], x, x[-2 : -half - 2 : -1]))
    else:
        padded = np.concatenate((np.full(half, x[0]), x, np.full(half, x[-1])))
    windows = np.lib.stride_tricks.sliding_window_view(padded, size)
    out = np.empty(x.size, dtype=float)
    # The middle of each window is one of its elements, so a partition at it gives the sort's number
    # (NaN sorts last in both); in chunks of 0.7 MB, not one 70 MB copy at 120 Hz for an hour (chunks of
    # 5 MB raised the process's peak RSS by 57 MB: glibc then keeps later arrays of that size on its heap).
    for a in range(0, x.size, MEDIAN_CHUNK):
        out[a : a + MEDIAN_CHUNK] = np.partition(windows[a : a + MEDIAN_CHUNK], half, axis=1)[:, half]
    return out


TWO_PI = 2.0 * math.pi


def wrap_angle(a: np.ndarray | float) -> np.ndarray:
    """Angles on [-pi, pi): (a + pi) mod 2 pi - pi.

    The floating-point remainder is slow (every residual of every fit is wrapped), and for
    |a + pi| < 2 pi, where nearly all angles are, it is a + pi itself, or a + pi + 2 pi below zero:
    the same numbers as np.remainder's, which the rest (and NaN) still go through.
    """
    x = np.asarray(a, dtype=float) + math.pi
    if x.ndim == 0:
        return x % TWO_PI - math.pi
    out = x - math.pi
    below = np.flatnonzero(x < 0)
    if below.size:
        out[below] = (x[below] + TWO_PI) - math.pi
    near = np.abs(x) < TWO_PI
    if not near.all():
        far = np.flatnonzero(~near)
        out[far] = x[far] % TWO_PI - math.pi
    return out


def isin_sorted(t: np.ndarray, known: np.ndarray) -> np.ndarray:
    """np.isin(t, known) for a sorted `known`, by binary search (np.isin sorts both, and imports numpy.ma)."""
    if known.size == 0:
        return np.zeros(t.size, dtype=bool)
    return known[np.minimum(np.searchsorted(known, t), known.size - 1)] == t
