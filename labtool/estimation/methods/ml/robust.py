"""The Huber loss, and the noise levels and serial correlation read from ml's residuals."""

from __future__ import annotations

import math

import numpy as np

from labtool.estimation.stats import mad_sigma, median
from labtool.estimation.trajectory import (
    TrackBlock,
)

HUBER_SCALE = 3.0


CORRELATED = 0.3  # lag-1 autocorrelation of position residuals above which white-noise errors are not trusted


LONG_LAG = 1.0  # s; residuals still correlated (> LONG_RANGE) this far apart: slip or a camera error


LONG_RANGE = 0.1


def _robust_sigma(r: np.ndarray) -> float:
    """RMS of the residuals within 4 robust standard deviations of zero."""
    if r.size == 0:
        return math.nan
    mad = mad_sigma(r)
    inl = np.abs(r) <= 4.0 * mad if mad > 0 else np.ones(r.size, dtype=bool)
    return float(np.sqrt(np.mean(r[inl] ** 2))) if inl.any() else mad


def _noise(raw: list[np.ndarray]) -> tuple[float, float]:
    allr = np.vstack(raw)
    return _robust_sigma(allr[:, :2].ravel()), _robust_sigma(allr[:, 2])


def _lag1(raw: list[np.ndarray], col: slice, scale: float = math.inf, lag: int = 1) -> float:
    """Autocorrelation at `lag` of residuals clipped at HUBER_SCALE * scale (so two wild frames cannot)."""
    num = den = 0.0
    for r in raw:
        v = np.clip(r[:, col], -HUBER_SCALE * scale, HUBER_SCALE * scale)
        num += float(np.sum(v[:-lag] * v[lag:])) if v.shape[0] > lag else 0.0
        den += float(np.sum(v * v))
    return num / den if den > 0 else 0.0


def _correlation(
    raw: list[np.ndarray], sigma: tuple[float, float], tracks: list
) -> tuple[float, float, float]:
    """Lag-1 autocorrelation of the position and heading residuals, and the larger one at 1 s."""
    rho_xy = 0.5 * (_lag1(raw, slice(0, 1), sigma[0]) + _lag1(raw, slice(1, 2), sigma[0]))
    rho_th = _lag1(raw, slice(2, 3), sigma[1])
    dt = float(median(np.concatenate([np.diff(t.t) for t in tracks if len(t) > 1])))
    k = max(2, round(LONG_LAG / dt)) if dt > 0 else 20
    far = max(
        0.5 * (_lag1(raw, slice(0, 1), sigma[0], k) + _lag1(raw, slice(1, 2), sigma[0], k)),
        _lag1(raw, slice(2, 3), sigma[1], k),
    )
    return rho_xy, rho_th, far


def _huber(r: np.ndarray) -> tuple[float, np.ndarray]:
    """Huber cost (quadratic within HUBER_SCALE) and the IRLS weights psi(r)/r."""
    return _huber_cost(r), _huber_weights(r)


def _huber_cost(r: np.ndarray) -> float:
    """The Huber cost: r^2, and past HUBER_SCALE the linear branch, written over the few that are.

    Past HUBER_SCALE exactly when r^2 is past its square (rounding is monotonic), so one product
    serves the test and the quadratic branch: the fit asks for a cost at every trial step, over
    every sample of an hour, and the outliers are a few in a thousand.
    """
    q = r * r
    big = np.flatnonzero(q > HUBER_SCALE * HUBER_SCALE)
    if big.size:
        q[big] = HUBER_SCALE * (2.0 * np.abs(r[big]) - HUBER_SCALE)
    return float(np.sum(q))


def _huber_weights(r: np.ndarray) -> np.ndarray:
    """The IRLS weights psi(r)/r of the Huber loss: 1 within HUBER_SCALE, HUBER_SCALE/|r| past it."""
    w = np.ones_like(r)
    big = np.flatnonzero(np.abs(r) > HUBER_SCALE)
    w[big] = HUBER_SCALE / np.abs(r[big])
    return w


def _cost(r: np.ndarray, robust: bool) -> float:
    return _huber_cost(r) if robust else float(r @ r)


def _weight(r: np.ndarray, robust: bool) -> np.ndarray:
    """The IRLS weights of one block's residuals (all 1 without the Huber loss)."""
    return _huber_weights(r) if robust else np.ones_like(r)


def _weights(blocks: list[TrackBlock], robust: bool) -> list[np.ndarray]:
    return [_weight(b.r, robust) for b in blocks]
