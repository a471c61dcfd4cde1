"""Putting encoder readings and camera poses on one time line.

Encoder counts are cumulative, so interpolating them linearly between two
readings at a camera time is exact for constant wheel speed and never
accumulates error; extrapolating past the readings is never done, and an
interval where the encoder stream has a gap is masked instead of bridged.

Two clocks also have to be brought together: link jitter on arrival times is
removed with the running minimum of the delay, and a constant offset between
camera and encoder stamps is estimated from the motion itself. Everything here
works on plain arrays so that the estimators can call it directly.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from labtool.errors import NotIdentifiable
from labtool.estimation.stats import median


def interpolate_counts(
    enc_t: np.ndarray,
    counts: np.ndarray,
    t: np.ndarray,
    *,
    max_gap: float = 0.25,
) -> tuple[np.ndarray, np.ndarray]:
    """Counts (one column or several, shape (N,) or (N, k)) at times t, and a mask of valid times.

    A time is valid when it lies within the encoder readings (no extrapolation)
    and the two readings around it are at most `max_gap` seconds apart.
    """
    enc_t = np.asarray(enc_t, dtype=float)
    t = np.asarray(t, dtype=float)
    counts = np.asarray(counts, dtype=float)
    single = counts.ndim == 1
    cols = counts[:, None] if single else counts
    if enc_t.size < 2:
        out = np.full((t.size, cols.shape[1]), np.nan)
        return (out[:, 0] if single else out), np.zeros(t.size, dtype=bool)
    idx = np.searchsorted(enc_t, t, side="right")
    inside = (t >= enc_t[0]) & (t <= enc_t[-1])
    hi = np.clip(idx, 1, enc_t.size - 1)
    lo = hi - 1
    gap = enc_t[hi] - enc_t[lo]
    valid = inside & (gap <= max_gap) & (gap > 0)
    frac = np.where(gap > 0, (t - enc_t[lo]) / np.where(gap > 0, gap, 1.0), 0.0)
    out = cols[lo] + (cols[hi] - cols[lo]) * frac[:, None]
    out[~valid] = np.nan
    return (out[:, 0] if single else out), valid


def usable_intervals(t: np.ndarray, ok: np.ndarray, *, max_gap: float) -> np.ndarray:
    """For consecutive frames k, k+1: True when both are `ok` and at most `max_gap` s apart.

    An interval that spans a missing or rejected frame, or a stall of the
    camera, is masked: differencing across it would hide a gap in the data.
    """
    t = np.asarray(t, dtype=float)
    ok = np.asarray(ok, dtype=bool)
    if t.size < 2:
        return np.zeros(0, dtype=bool)
    return ok[:-1] & ok[1:] & (np.diff(t) <= max_gap)


@dataclass(frozen=True)
class LinkDelayCorrection:
    """Times mapped onto the receiver's clock as if every message had the smallest delay seen."""

    t: np.ndarray  # corrected times (arrival where the sender stamp is missing)
    offset: np.ndarray  # estimated (receiver clock - sender clock + minimum delay) per row
    delay: np.ndarray  # arrival - corrected: the excess delay removed, >= 0


def correct_link_delay(
    sender_t: np.ndarray, arrival_t: np.ndarray, *, window: float | None = 30.0
) -> LinkDelayCorrection:
    """Remove link jitter from arrival times using the sender's own stamps.

    A delay is never negative, so the minimum of (arrival - sender stamp) over
    a window is the clock offset plus the smallest delay, to about a
    millisecond (Olson, IROS 2010); the window (centred, seconds) follows a slow
    clock drift, `window=None` uses the whole record. Rows without a sender
    stamp (NaN) keep their arrival time.
    """
    sender = np.asarray(sender_t, dtype=float)
    arrival = np.asarray(arrival_t, dtype=float)
    if sender.shape != arrival.shape:
        raise ValueError("sender and arrival stamps must have the same length")
    both = np.isfinite(sender) & np.isfinite(arrival)
    offset = np.full(arrival.shape, np.nan)
    corrected = arrival.copy()
    if not np.any(both):
        return LinkDelayCorrection(corrected, offset, np.zeros_like(arrival))
    ts, d = arrival[both], arrival[both] - sender[both]
    order = np.argsort(ts, kind="stable")
    if window is None:
        mins = np.full(d.size, d.min())
    else:
        mins = np.empty(d.size)
        mins[order] = _sliding_min(ts[order], d[order], window / 2)
    offset[both] = mins
    corrected[both] = sender[both] + mins
    return LinkDelayCorrection(corrected, offset, arrival - corrected)


def _sliding_min(t: np.ndarray, v: np.ndarray, half: float) -> np.ndarray:
    """min of v over |t_j - t_i| <= half for each i (t sorted), in O(n) with a monotonic deque."""
    n = t.size
    out = np.empty(n)
    window: deque[int] = deque()
    j = 0
    for i in range(n):
        while j < n and t[j] <= t[i] + half:
            while window and v[window[-1]] >= v[j]:
                window.pop()
            window.append(j)
            j += 1
        while t[window[0]] < t[i] - half:
            window.popleft()
        out[i] = v[window[0]]
    return out


@dataclass(frozen=True)
class TimeOffset:
    """Camera stamp minus encoder-clock time of the same instant: camera times - offset align."""

    offset: float  # s, refined
    coarse: float  # s, from the heading-rate cross-correlation
    correlation: float  # normalised peak correlation of the two heading rates
    residual_rms: float  # rad, camera heading minus scaled encoder heading at the optimum
    samples: int


def estimate_time_offset(
    enc_t: np.ndarray,
    left: np.ndarray,
    right: np.ndarray,
    pose_t: np.ndarray,
    pose_theta: np.ndarray,
    *,
    ok: np.ndarray | None = None,
    max_offset: float = 0.3,
    grid_dt: float = 0.002,
    max_gap: float = 0.25,
    min_correlation: float = 0.5,
) -> TimeOffset:
    """A constant camera-vs-encoder time offset recovered from the motion itself.

    `left`, `right` are cumulative encoder counts (or wheel angles: any scale).
    The camera heading is modelled as a_R*right + a_L*left + c, the paper's
    step-1 relation, fitted for each trial offset, so no nominal parameters are
    needed and unequal wheel radii do not bias the result. First the heading
    rates are cross-correlated on a common grid (lags up to `max_offset`); then
    the offset is refined by minimising the residual of that fit over the `ok`
    frames (the approach of Kalibr). The robot must turn at varying rates for
    the offset to be identifiable.
    """
    enc_t = np.asarray(enc_t, dtype=float)
    wheels = np.column_stack([np.asarray(right, dtype=float), np.asarray(left, dtype=float)])
    pt = np.asarray(pose_t, dtype=float)
    th = np.asarray(pose_theta, dtype=float)
    keep = np.isfinite(pt) & np.isfinite(th)
    if ok is not None:
        keep &= np.asarray(ok, dtype=bool)
    pt, th = pt[keep], th[keep]
    # Across a gap in the camera's poses the number of turns is unknown: unwrap each contiguous
    # stretch on its own and give each its own heading constant in the fit.
    segment = np.concatenate([[0], np.cumsum(np.diff(pt) > max_gap)]) if pt.size else np.zeros(0, int)
    th = np.concatenate([np.unwrap(th[segment == k]) for k in range(int(segment[-1]) + 1)]) if pt.size else th
    good_enc = np.isfinite(enc_t) & np.all(np.isfinite(wheels), axis=1)
    enc_t, wheels = enc_t[good_enc], wheels[good_enc]
    if pt.size < 20 or enc_t.size < 20:
        raise NotIdentifiable(
            "too few camera poses or encoder readings to estimate the camera time offset "
            "(need at least 20 of each)."
        )
    lo = max(enc_t[0], pt[0]) + max_offset
    hi = min(enc_t[-1], pt[-1]) - max_offset
    if hi - lo < 20 * max_offset:
        raise NotIdentifiable(
            "the camera and encoder recordings overlap too briefly to estimate their time offset."
        )

    def fit(d: float, ts: np.ndarray, ths: np.ndarray, seg: np.ndarray) -> tuple[np.ndarray, float]:
        """Least squares of heading = a_R*right + a_L*left + c_segment at offset d: (a_R, a_L), SSR."""
        labels, seg_index = np.unique(seg, return_inverse=True)
        design = np.zeros((ts.size, 2 + labels.size))
        design[:, 0] = np.interp(ts - d, enc_t, wheels[:, 0])
        design[:, 1] = np.interp(ts - d, enc_t, wheels[:, 1])
        design[np.arange(ts.size), 2 + seg_index] = 1.0
        # Small normal equations, scaled: a threaded LAPACK solve of the tall matrix is slower
        # than the whole fit when other processes share the cores.
        scale = np.sqrt(np.sum(design**2, axis=0))
        scale[scale == 0] = 1.0
        design /= scale
        coef = np.linalg.lstsq(design.T @ design, design.T @ ths, rcond=None)[0]
        r = ths - design @ coef
        return coef[:2] / scale[:2], float(r @ r)

    inside = _covered(enc_t, pt, max_gap)
    coef, _ = fit(0.0, pt[inside], th[inside], segment[inside])
    enc_heading = coef[0] * wheels[:, 0] + coef[1] * wheels[:, 1]

    grid = np.arange(lo - max_offset, hi + max_offset, grid_dt)
    lags = round(max_offset / grid_dt)
    cam_rate = _rate_on_grid(pt, th, grid, max_gap)
    enc_rate = _rate_on_grid(enc_t, enc_heading, grid, max_gap)
    period = float(median(np.diff(pt)))
    width = max(1, round(2 * period / grid_dt))
    cam_rate, enc_rate = _smooth(cam_rate, width), _smooth(enc_rate, width)
    core = slice(lags, grid.size - lags)
    a = np.nan_to_num(cam_rate[core] - np.nanmean(cam_rate[core]))
    scores = np.empty(2 * lags + 1)
    for i, k in enumerate(range(-lags, lags + 1)):
        b = enc_rate[lags - k : grid.size - lags - k]
        b = np.nan_to_num(b - np.nanmean(b))
        denom = np.linalg.norm(a) * np.linalg.norm(b)
        scores[i] = float(a @ b / denom) if denom > 0 else 0.0
    best = int(np.argmax(scores))
    correlation = float(scores[best])
    if correlation < min_correlation:
        raise NotIdentifiable(
            f"the camera and encoder heading rates do not match (correlation {correlation:.2f}): "
            "the time offset needs a recording in which the robot turns at varying rates."
        )
    shift = 0.0
    if 0 < best < scores.size - 1:
        y0, y1, y2 = scores[best - 1 : best + 2]
        curvature = y0 - 2 * y1 + y2
        if curvature < 0:
            shift = 0.5 * (y0 - y2) / curvature
    coarse = (best - lags + shift) * grid_dt

    bracket = max(5 * grid_dt, width * grid_dt / 2)
    sel = (pt - coarse - bracket >= enc_t[0]) & (pt - coarse + bracket <= enc_t[-1])
    sel &= _covered(enc_t, pt - coarse, max_gap)
    ts, ths, segs = pt[sel], th[sel], segment[sel]
    if ts.size < 20:
        raise NotIdentifiable("too few camera poses overlap the encoder readings to refine the offset.")
    from scipy.optimize import minimize_scalar  # 0.4 s to import: only when an offset is fitted

    res = minimize_scalar(
        lambda d: fit(d, ts, ths, segs)[1],
        bounds=(coarse - bracket, coarse + bracket),
        method="bounded",
        options={"xatol": 1e-6},
    )
    offset = float(res.x)
    return TimeOffset(
        offset=offset,
        coarse=float(coarse),
        correlation=correlation,
        residual_rms=float(np.sqrt(fit(offset, ts, ths, segs)[1] / ts.size)),
        samples=int(ts.size),
    )


def _covered(t: np.ndarray, query: np.ndarray, max_gap: float) -> np.ndarray:
    """True where query lies within t and between two samples at most max_gap apart."""
    idx = np.clip(np.searchsorted(t, query, side="right"), 1, t.size - 1)
    return (query >= t[0]) & (query <= t[-1]) & (t[idx] - t[idx - 1] <= max_gap)


def _rate_on_grid(t: np.ndarray, value: np.ndarray, grid: np.ndarray, max_gap: float) -> np.ndarray:
    """Derivative of the linear interpolant on the grid; NaN outside the data or across gaps."""
    v = np.interp(grid, t, value)
    rate = np.gradient(v, grid)
    covered = _covered(t, grid, max_gap)
    # np.gradient looks one step either side: a point next to a gap sees across it.
    covered[1:-1] &= covered[:-2] & covered[2:]
    rate[~covered] = np.nan
    return rate


def _smooth(x: np.ndarray, width: int) -> np.ndarray:
    """Moving average that ignores NaNs (NaN where the whole window is NaN)."""
    if width <= 1:
        return x
    valid = np.isfinite(x)
    kernel = np.ones(width)
    num = np.convolve(np.where(valid, x, 0.0), kernel, mode="same")
    den = np.convolve(valid.astype(float), kernel, mode="same")
    with np.errstate(invalid="ignore", divide="ignore"):
        out = num / den
    out[den < width / 2] = np.nan
    return out
