"""Recursive least squares: live estimates while the robot drives (the paper's Fig. 4).

Both steps of `paper` run recursively, in information form: exponentially
weighted sums of the instrument-regressor products, solved (2x2 and 1x1)
after every camera increment. A forgetting factor keeps the covariance from
collapsing on long runs (a plain RLS becomes certain of whatever it saw first
and stops tracking); its memory is 1/(1 - forgetting) increments, 2000 (100 s
at 20 Hz) by default.

Like `paper`, step 1 uses the regressors `lag` increments before and after as
its instrument against the encoder quantisation bias, so the live estimator
processes each increment `lag` increments late (0.25 s at 20 Hz; `flush`
at the end of a run); step 2 uses the regressor `lag` increments earlier.
The covariance follows from the pose-noise structure of increments, with
the forgetting weights carried through.

`RecursiveEstimator` takes samples one at a time, as the experiment engine
receives them; `estimate` runs the same recursion vectorised over a session's
tracks. On the same data both give the same series: the live one cuts its
increment chain where `TrackSet.increment_tracks` cuts the batch's tracks (an
encoder gap, a camera gap of more than CAMERA_GAP_FRAMES frames) and reads a
camera faster than 20 Hz every few frames as it does.

Neither models the marker's pose on the robot: the camera poses are taken as
those of the point the tracker was told is the axle (the configured marker).
"""

from __future__ import annotations

import itertools
import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from labtool.estimation.preparation.encoders import DEFAULT_MAX_GAP
from labtool.estimation.preparation.grid import CAMERA_GAP_FRAMES, camera_stride, instrument_lag_of
from labtool.estimation.result import Estimate
from labtool.estimation.stats import Z95, EwSum, lagged_instruments
from labtool.estimation.tracks import Track, TrackSet, wrap_angle
from labtool.estimation.trajectory import sinc_half
from labtool.kinematics.params import PARAM_NAMES, Params

DEFAULT_FORGETTING = 0.9995
HEADING_FORGETTING = 0.99  # memory of the heading offset used to project displacements (~5 s)
PRIOR_WEIGHT = 1e-6  # weight of the nominal values before any data (information units of one increment)
MIN_ROWS = 20  # increments before an estimate is reported
RHO_GATE = 0.01  # relative std of -alpha_R/alpha_L below which step 2 starts
# Camera steps the live estimator measures the sampling on (frame period, encoder period) before its
# first increment, where they are not given: 3 s at 20 Hz, 1 s at 60 Hz. Twenty (what the first
# estimate needs anyway) put a 60 Hz camera with 4 ms of jitter at 16.1 ms a frame, 3 % off.
WARMUP_STEPS = 60


@dataclass
class RlsOptions:
    forgetting: float = DEFAULT_FORGETTING
    lag: int | None = None  # instrument lag in increments; None: from the sampling (TrackSet.instrument_lag)


@dataclass
class RlsSeries:
    """Estimates after every increment: times, values (n, 3) and standard deviations (n, 3)."""

    t: np.ndarray
    values: np.ndarray
    std: np.ndarray

    def decimated(self, max_points: int = 400) -> dict[str, list[float]]:
        n = self.t.size
        idx = np.linspace(0, n - 1, min(max_points, n)).astype(int) if n else np.empty(0, int)
        idx = idx[np.concatenate(([True], idx[1:] != idx[:-1]))] if n else idx  # np.unique of a sorted run
        out: dict[str, list[float]] = {"t": self.t[idx].tolist()}
        for k, name in enumerate(PARAM_NAMES):
            out[name] = self.values[idx, k].tolist()
            out[f"{name}_std"] = self.std[idx, k].tolist()
        return out


@dataclass
class RlsResult:
    estimate: Estimate
    series: RlsSeries


# --------------------------------------------------------------------------- shared algebra


def _params_cov(
    alpha: np.ndarray, r_left: np.ndarray, cov1: np.ndarray, var2: np.ndarray, g: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vectorised eq. 19-21 with the step-1 -> step-2 propagation.

    Returns the (n, 3) values, their (n, 3) standard deviations and the full
    3x3 covariance of the last row (the series needs only the diagonals).
    """
    ar, al, rl = alpha[:, 0], alpha[:, 1], r_left
    n = ar.size
    cov3 = np.zeros((n, 3, 3))
    cov3[:, :2, :2] = cov1
    cg = (cov1 @ g[:, :, None])[:, :, 0]
    cov3[:, :2, 2] = cg
    cov3[:, 2, :2] = cg
    cov3[:, 2, 2] = np.sum(g * cg, axis=1) + var2
    J = np.zeros((n, 3, 3))
    J[:, 0] = np.column_stack([-rl / al, ar * rl / al**2, -ar / al])
    J[:, 1, 2] = 1.0
    J[:, 2] = np.column_stack([np.zeros(n), rl / al**2, -1.0 / al])
    values = np.column_stack([-ar / al * rl, rl, -rl / al])
    var = np.sum((J @ cov3) * J, axis=2)
    last = J[-1] @ cov3[-1] @ J[-1].T
    return values, np.sqrt(np.clip(var, 0.0, None)), last


def _inv2(m: np.ndarray) -> np.ndarray:
    """Inverses of a stack of 2x2 matrices (n, 2, 2), in closed form (np.linalg.inv is 10x slower here)."""
    det = m[:, 0, 0] * m[:, 1, 1] - m[:, 0, 1] * m[:, 1, 0]
    out = np.empty_like(m)
    out[:, 0, 0] = m[:, 1, 1] / det
    out[:, 1, 1] = m[:, 0, 0] / det
    out[:, 0, 1] = -m[:, 0, 1] / det
    out[:, 1, 0] = -m[:, 1, 0] / det
    return out


def _rho_gradient(alpha: np.ndarray) -> np.ndarray:
    """d(-alpha_R/alpha_L)/d(alpha_R, alpha_L)."""
    return np.column_stack([-1.0 / alpha[:, 1], alpha[:, 0] / alpha[:, 1] ** 2])


# --------------------------------------------------------------------------- batch (vectorised)

# Rows summed at a time: 32 kB a column of the tables (whole-session ones took 93 MB on an hour at
# 120 Hz); on that hour 1024 rows took 25-40 % more time, 16384 rows 7 MB more memory.
CHUNK = 4096


def estimate(trackset: TrackSet, options: RlsOptions | None = None, *, chunk: int = CHUNK) -> RlsResult:
    """The live estimator's series on a whole session, the recursion vectorised.

    It runs on a thread beside the main fit, whose freed memory glibc keeps for that thread: the
    running sums therefore go `chunk` rows at a time (an hour at 120 Hz in whole-session tables of
    products and sums took ~93 MB), and only what later rows and the series need is kept per row.
    The numbers do not depend on `chunk` (`EwSum` carries the sums on as one pass would).
    """
    options = options or RlsOptions()
    lam = options.forgetting
    lag = trackset.instrument_lag if options.lag is None else options.lag
    nominal = trackset.nominal
    tracks = trackset.increment_tracks  # cut at camera gaps, as paper's (`TrackSet.increment_tracks`)
    starts = np.cumsum([0] + [len(tr) - 1 for tr in tracks])  # each track's first row, and the end
    A, Y, Z, used, first, T = _step1_rows(tracks, lag)
    u = np.flatnonzero(used)
    if u.size < MIN_ROWS:
        raise ValueError("too few increments for the recursive estimate")
    alpha0 = np.array([nominal.alpha_right, nominal.alpha_left])
    alpha, cov1, rel, sig1 = _step1(A, Y, Z, u, first, lam, alpha0, chunk)
    del A, Y, Z  # step 2 reads none of them
    X2, Y2, U2, SR = _step2_table(tracks, starts, u, alpha, alpha0, chunk)
    Z2 = np.full(X2.size, np.nan)
    for start, stop in itertools.pairwise(starts):
        if stop - start > lag:
            Z2[start + lag : stop] = X2[start : stop - lag]
    v = u[_gate(rel) :]
    v = v[np.isfinite(Z2[v])]  # step 2's instrument is the regressor `lag` rows before, in the same track
    if v.size == 0:
        raise ValueError("too few increments for step 2 of the recursive estimate")
    at = np.searchsorted(u, v)  # where the rows of step 2 are among the step-1 updates
    track = np.searchsorted(starts, v, side="right")
    first2 = np.concatenate(([True], track[1:] != track[:-1]))
    values, std = np.empty((v.size, 3)), np.empty((v.size, 3))
    sums, noise = EwSum(lam), _NoiseStructure(lam)
    r0 = nominal.r_left
    for lo in range(0, v.size, chunk):
        s = slice(lo, lo + chunk)
        rows, k = v[s], at[s]
        x2u, y2u, z2u, U2u, sru = X2[rows], Y2[rows], Z2[rows], U2[rows], SR[rows]
        decay2 = lam ** np.arange(lo + 1, lo + rows.size + 1)
        # The regressor is linear in rho, x = (rho sr + sl)/2: keeping the two sums apart lets every row
        # use the newest rho instead of the one in force when it arrived (which would bias rL early on).
        # A row's own update is the alpha in force at it, so its q is its sl/2.
        rho = -alpha[k, 0] / alpha[k, 1]
        pp, qq = 0.5 * sru, x2u - 0.5 * rho * sru
        s_zsr, s_zq, s_zy, s_pp, s_qq, s_pq, s_yp, s_yq, s_yy, s_one = sums(
            np.array(
                [
                    z2u * pp,
                    z2u * qq,
                    z2u * y2u,
                    pp * pp,
                    qq * qq,
                    pp * qq,
                    y2u * pp,
                    y2u * qq,
                    y2u**2,
                    np.ones(rows.size),
                ]
            ).T
        ).T
        Szx = rho * s_zsr + s_zq + PRIOR_WEIGHT * decay2
        Szy2 = s_zy + PRIOR_WEIGHT * decay2 * r0
        r_left = Szy2 / Szx
        # RSS at the current (rho, rL): y - rL (rho p + q) with p = sr/2, q = sl/2.
        b1, b2 = r_left * rho, r_left
        rss2 = s_yy - 2 * (b1 * s_yp + b2 * s_yq) + b1 * b1 * s_pp + 2 * b1 * b2 * s_pq + b2 * b2 * s_qq
        sig2 = np.clip(rss2, 0.0, None) / (2.0 * s_one)
        M2 = noise((z2u[:, None] * U2u)[:, None, :], first2[s])[:, 0, 0]
        var2 = sig2 * M2 / Szx**2
        # d rL / d rho: the regressor is (rho sr + sl)/2, so d rL/d rho = -rL sum(z sr/2)/sum(z x).
        drho = -r_left * s_zsr / Szx
        alpha2 = alpha[k]
        g = drho[:, None] * _rho_gradient(alpha2)
        values[s], std[s], cov_last = _params_cov(alpha2, r_left, cov1[k], var2, g)
    series = RlsSeries(T[v], values, std)
    final = Estimate(
        "rls",
        Params.from_array(values[-1]),
        0.5 * (cov_last + cov_last.T),
        {
            "forgetting": lam,
            "memory_increments": 1.0 / (1.0 - lam) if lam < 1 else math.inf,
            "instrument_lag": lag,
            "n_updates": int(u.size),
            "step2_start": float(T[v[0]]),
            "sigma_theta": float(np.sqrt(sig1)),
            "sigma_xy": float(np.sqrt(sig2[-1])),
        },
    )
    return RlsResult(final, series)


def _step1_rows(
    tracks: list[Track], lag: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Step 1's rows of all tracks in time order: wheel-angle increments A, heading increments Y,
    instruments Z, whether a row is used (its instrument exists), whether it is its track's first
    used row, and its time."""
    a_rows, y_rows, z_rows, used_rows, first_rows, t_rows = [], [], [], [], [], []
    for tr in tracks:
        a = np.column_stack([np.diff(tr.phi_r), np.diff(tr.phi_l)])
        n = a.shape[0]
        z = lagged_instruments(a, lag)  # before and after, as paper does (the live one waits for "after")
        used = np.all(np.isfinite(z), axis=1)
        first = np.zeros(n, dtype=bool)
        if used.any():
            first[int(np.argmax(used))] = True
        a_rows.append(a)
        y_rows.append(np.diff(tr.theta))
        z_rows.append(z)
        used_rows.append(used)
        first_rows.append(first)
        t_rows.append(tr.t[1:])
    return (
        np.vstack(a_rows),
        np.concatenate(y_rows),
        np.vstack(z_rows),
        np.concatenate(used_rows),
        np.concatenate(first_rows),
        np.concatenate(t_rows),
    )


def _step1(
    A: np.ndarray,
    Y: np.ndarray,
    Z: np.ndarray,
    u: np.ndarray,
    first: np.ndarray,
    lam: float,
    alpha0: np.ndarray,
    chunk: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.float64]:
    """Step 1 after each used row `u`: alpha (n, 2), its covariance (n, 2, 2) and the relative std of
    rho (n,) that `_gate` reads; and the heading's noise variance after the last."""
    n = u.size
    alpha, cov1, rel = np.empty((n, 2)), np.empty((n, 2, 2)), np.empty(n)
    sums, noise = EwSum(lam), _NoiseStructure(lam)
    for lo in range(0, n, chunk):
        rows = u[lo : lo + chunk]
        s = slice(lo, lo + rows.size)
        Au, Yu, Zu = A[rows], Y[rows], Z[rows]
        decay = lam ** np.arange(lo + 1, lo + rows.size + 1)
        # All running sums of step 1 in one pass (each costs a pass over the rows), the columns
        # column-major (np.array(rows).T), as EwSum sums them fastest: z a', z y, 1, a a', a y, y^2.
        z0, z1, a0, a1 = Zu[:, 0], Zu[:, 1], Au[:, 0], Au[:, 1]
        products = [z0 * a0, z0 * a1, z1 * a0, z1 * a1, z0 * Yu, z1 * Yu, np.ones(rows.size)]
        products += [a0 * a0, a0 * a1, a1 * a0, a1 * a1, a0 * Yu, a1 * Yu, Yu**2]
        S = sums(np.array(products).T)
        Sza = S[:, 0:4].reshape(-1, 2, 2) + PRIOR_WEIGHT * decay[:, None, None] * np.eye(2)
        Szy = S[:, 4:6] + PRIOR_WEIGHT * decay[:, None] * alpha0
        Sinv = _inv2(Sza)
        alpha[s] = (Sinv @ Szy[:, :, None])[:, :, 0]
        al = alpha[s]
        weight = S[:, 6]
        # Residual sum of squares of all rows at the *current* estimate, from running sums (the residuals
        # of early rows at their early estimates would inflate the noise for as long as they are remembered).
        Saa = S[:, 7:11].reshape(-1, 2, 2)
        Say = S[:, 11:13]
        Syy = S[:, 13]
        rss1 = (
            Syy
            - 2 * np.sum(al * Say, axis=1)
            + np.sum(al[:, :, None] * Saa * al[:, None, :], axis=(1, 2))
        )
        sig1 = np.clip(rss1, 0.0, None) / (2.0 * weight)
        M1 = noise(Zu[:, :, None], first[rows])
        cov1[s] = sig1[:, None, None] * (Sinv @ M1 @ Sinv.transpose(0, 2, 1))
        rel[s] = _rho_relative_std(al, cov1[s])
    return alpha, cov1, rel, sig1[-1]


def _rho_relative_std(alpha: np.ndarray, cov1: np.ndarray) -> np.ndarray:
    g = _rho_gradient(alpha)
    var = np.sum(g[:, :, None] * cov1 * g[:, None, :], axis=(1, 2))
    return np.sqrt(np.clip(var, 0.0, None)) / np.abs(alpha[:, 0] / alpha[:, 1])


def _gate(rel: np.ndarray) -> int:
    """First step-1 update after which step 2 may start: MIN_ROWS updates and rho known within RHO_GATE
    (`rel`, the relative std of rho after each update).

    The live estimator opens the same gate; the fallback for data that never reach RHO_GATE is batch-only.

    Step 2's regressor uses the step-1 estimate in force; rows regressed with
    an early, poor alpha would bias rL for as long as the memory keeps them.
    """
    ready = (np.arange(rel.size) >= MIN_ROWS - 1) & (rel < RHO_GATE)
    if not ready.any():  # never that precise: start where it was most precise, the errors will say so
        return MIN_ROWS - 1 + int(np.argmin(rel[MIN_ROWS - 1 :])) if rel.size >= MIN_ROWS else rel.size - 1
    return int(np.argmax(ready))


class _NoiseStructure:
    """Exponentially weighted sum of the pose-noise coefficients of increments (see stats.fit_increments),
    fed the rows chunk by chunk.

    W[k] (k x d) is the instrument row k times the unit projection vector(s).
    An increment's noise is n[k+1] - n[k]; with weights lam^(K-k), pose noise
    n[j] gets lam^(K-j) (lam W[j-1] - W[j]) inside a track, the track's last
    pose its own term, and the newest pose W[K]. A chunk's first row needs the
    row before it, kept from the chunk before.
    """

    def __init__(self, lam: float) -> None:
        self.lam = lam
        self._sums = EwSum(lam * lam)
        self._last: np.ndarray | None = None  # the previous chunk's last W (1, k, d)

    def __call__(self, W: np.ndarray, first: np.ndarray) -> np.ndarray:
        """The sums after each row of W (n, k, d); `first` marks the first row of a track."""
        lam = self.lam
        before = np.zeros((1, *W.shape[1:])) if self._last is None else self._last
        prev = np.concatenate([before, W[:-1]])
        self._last = W[-1:].copy()
        d = np.where(first[:, None, None], -W, lam * prev - W)
        D = d @ d.transpose(0, 2, 1)
        # A track's last pose, closed when the next track starts.
        close = lam * prev
        D += np.where(first[:, None, None], close @ close.transpose(0, 2, 1), 0.0)
        Mp = self._sums(D.reshape(D.shape[0], -1)).reshape(D.shape)
        return Mp + W @ W.transpose(0, 2, 1)


def _step2_table(
    tracks: list[Track], starts: np.ndarray, u: np.ndarray, alpha: np.ndarray, alpha0: np.ndarray, chunk: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Regressor, projected displacement, heading unit vector and dphi_R*sinc of every row.

    Each row uses the step-1 estimate in force at it (the latest update `u` at or before it, `alpha0`
    before the first). The heading offset is an exponentially weighted mean of (theta - alpha . phi)
    over the track's samples up to the end of the increment; it restarts with every track.
    """
    rows = int(starts[-1])
    X2, Y2, U2, SR = np.empty(rows), np.empty(rows), np.empty((rows, 2)), np.empty(rows)
    for tr, start in zip(tracks, starts[:-1], strict=True):
        heading = EwSum(HEADING_FORGETTING)
        n = len(tr) - 1
        for lo in range(0, n, chunk):
            hi = min(lo + chunk, n)
            at = slice(start + lo, start + hi)
            pos = np.searchsorted(u, np.arange(at.start, at.stop), side="right") - 1
            al = np.where(pos[:, None] >= 0, alpha[np.clip(pos, 0, None)], alpha0)
            X2[at], Y2[at], U2[at], SR[at] = _step2_rows(tr, lo, hi, al, heading)
    return X2, Y2, U2, SR


def _step2_rows(
    tr: Track, lo: int, hi: int, alpha: np.ndarray, heading: EwSum
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """`_step2_table` of increments lo..hi-1 of a track, `heading` summing its samples up to `lo` already."""
    unseen = 0 if lo == 0 else lo + 1
    th, pr, pl = tr.theta[unseen : hi + 1], tr.phi_r[unseen : hi + 1], tr.phi_l[unseen : hi + 1]
    # At the ends of the increments: samples lo+1..hi.
    s1, st, sr_, sl_ = heading(np.array([np.ones(th.size), th, pr, pl]).T)[lo + 1 - unseen :].T
    ar, al = alpha[:, 0], alpha[:, 1]
    offset = (st - ar * sr_ - al * sl_) / s1
    pr, pl = tr.phi_r[lo : hi + 1], tr.phi_l[lo : hi + 1]
    hm = offset + ar * 0.5 * (pr[:-1] + pr[1:]) + al * 0.5 * (pl[:-1] + pl[1:])
    d_r, d_l = np.diff(pr), np.diff(pl)
    sinc = sinc_half(0.5 * (ar * d_r + al * d_l))
    c, s = np.cos(hm), np.sin(hm)
    y = np.diff(tr.x[lo : hi + 1]) * c + np.diff(tr.y[lo : hi + 1]) * s
    rho = -ar / al
    sr = d_r * sinc
    x = 0.5 * (rho * sr + d_l * sinc)
    return x, y, np.column_stack([c, s]), sr


# --------------------------------------------------------------------------- live


@dataclass
class RlsSnapshot:
    t: float
    params: Params
    cov: np.ndarray

    @property
    def std(self) -> np.ndarray:
        return np.sqrt(np.clip(np.diag(self.cov), 0.0, None))

    @property
    def ci95(self) -> tuple[np.ndarray, np.ndarray]:
        v = self.params.as_array()
        return v - Z95 * self.std, v + Z95 * self.std


class RecursiveEstimator:
    """Feed encoder readings and camera poses as they arrive; read `current` at any time.

    Poses wait until an encoder reading at or after their time arrives (the
    counts at a camera time are interpolated, never extrapolated). As the
    batch estimate's tracks (`TrackSet.increment_tracks`), the increment chain
    restarts -- its instrument window, its heading offset and its noise
    structure with it, and no increment spans the gap -- where the encoder
    stream has a gap longer than `max_gap` and where the camera lost the robot
    for more than CAMERA_GAP_FRAMES frames; a camera faster than one frame per
    MIN_INCREMENT is read every `camera_stride` frames, counted from the start
    of each stretch. Headings are unwrapped against the nominal turning, frame
    by frame, so any branch may come in.

    `frame` (the camera's frame period) and `lag` (the instrument lag) are what
    the batch estimate measures on the whole session (the median camera step,
    `TrackSet.instrument_lag`); not given, they are measured on the first
    WARMUP_STEPS camera steps, which are held until then and fed after: where
    step 2 would open sooner (after 1.1 s in one simulated session; 11.5 s in
    `labtool simulate`'s default) the first live estimate comes that much later.
    """

    def __init__(
        self,
        *,
        ticks_per_rev: float,
        nominal: Params,
        forgetting: float = DEFAULT_FORGETTING,
        lag: int | None = None,
        frame: float | None = None,
        max_gap: float = DEFAULT_MAX_GAP,
        keep_history: bool = True,
        warmup: int = WARMUP_STEPS,
    ) -> None:
        self.k = 2.0 * math.pi / ticks_per_rev
        self.nominal = nominal
        self.lam = forgetting
        self.lag = 5 if lag is None else lag
        self.frame = frame
        self.max_gap = max_gap
        self.keep_history = keep_history
        self._gap = math.inf if frame is None else CAMERA_GAP_FRAMES * frame
        self._stride = 1 if frame is None else camera_stride(frame)
        # Held until the sampling is known: ("e", t, left, right) and ("p", t, x, y, theta).
        self._warm: list[tuple] | None = [] if (lag is None or frame is None) else None
        self._warm_lag, self._warmup, self._warm_poses, self._warm_enc = lag is None, warmup, 0, 0
        self.history: list[RlsSnapshot] = []
        self._snapshot: RlsSnapshot | None = None
        self._enc: tuple[float, float, float] | None = None
        self._pending: deque[tuple[float, float, float, float]] = deque()
        self._alpha = np.array([nominal.alpha_right, nominal.alpha_left])
        # Step 1: instrument-regressor sums, noise structure, residuals
        self._Sza = PRIOR_WEIGHT * np.eye(2)
        self._Szy = PRIOR_WEIGHT * self._alpha.copy()
        self._M1p = np.zeros((2, 2))
        self._S1 = np.zeros(6)  # running a a^T (3 entries), a y (2), y y: residuals at the current alpha
        self._w1 = 0.0
        self._rows1 = 0
        self._cov1 = np.full((2, 2), np.inf)
        self._last_W1: np.ndarray | None = None
        # Step 2, which starts once step 1 has settled (see _gate)
        self._open = False
        self._Szsl = PRIOR_WEIGHT  # sum z (x - rho sr/2) = sum z sl/2, plus the prior's weight
        self._Szy2 = PRIOR_WEIGHT * nominal.r_left
        self._M2p = 0.0
        self._S2 = np.zeros(6)  # running pp, qq, pq, yp, yq, yy for step 2's residuals
        self._w2 = 0.0
        self._Szsr = 0.0
        self._last_W2: np.ndarray | None = None
        self._new_track()

    # -- input
    def add_encoder(self, t: float, left: int, right: int) -> None:
        if self._warm is not None:
            if not self._warm_poses:  # before any pose only the newest reading can matter: memory stays
                self._warm.clear()  # bounded while the camera has not seen the robot yet
                self._warm_enc = 0
            self._warm.append(("e", float(t), left, right))
            self._warm_enc += 1
            self._settle_when_ready()
            return
        self._add_encoder(t, left, right)

    def _add_encoder(self, t: float, left: int, right: int) -> None:
        phi_r, phi_l = right * self.k, left * self.k
        prev = self._enc
        if prev is not None and t - prev[0] > self.max_gap:
            self._pending = deque(p for p in self._pending if p[0] > t)  # poses in the gap are lost
            self.flush()
            prev = None
        self._enc = (float(t), phi_r, phi_l)
        while self._pending and self._pending[0][0] <= t:
            pt, x, y, th = self._pending.popleft()
            if prev is None or pt < prev[0]:
                continue  # before the first usable reading: nothing to interpolate from
            f = (pt - prev[0]) / (t - prev[0]) if t > prev[0] else 1.0
            self._sample(pt, x, y, th, prev[1] + f * (phi_r - prev[1]), prev[2] + f * (phi_l - prev[2]))

    def add_pose(
        self, t: float, x: float | None, y: float | None, theta: float | None, ok: bool = True
    ) -> None:
        if not ok or x is None or y is None or theta is None or not math.isfinite(theta):
            return  # positions without a heading feed no recursion: its step 1 regresses the heading
        if self._warm is not None:
            self._warm.append(("p", float(t), float(x), float(y), float(theta)))
            self._warm_poses += 1
            self._settle_when_ready()
            return
        self._pending.append((float(t), float(x), float(y), float(theta)))

    def flush(self) -> None:
        """End the current stretch: use its last increments, whose instruments have no 'after' side.

        Each increment waits `lag` increments for the second half of its
        instrument, so the newest estimate lags the data by that much (0.25 s
        at 20 Hz); call this when a run or phase ends to use everything.
        """
        if self._warm is not None:
            self._settle()  # a stretch shorter than the warm-up: measured on what there is
        while self._next < self._count:
            self._process(self._next, final=True)
        self._new_track()

    def _settle_when_ready(self) -> None:
        if self._warm_poses > self._warmup and self._warm_enc >= 2:
            self._settle()

    def _settle(self) -> None:
        """The sampling measured on the held samples as the batch measures it on a session; then they
        are fed."""
        held, self._warm = self._warm or [], None
        cam = np.array([e[1] for e in held if e[0] == "p"])
        enc = np.array([e[1] for e in held if e[0] == "e"])
        cam_steps = np.diff(cam)
        cam_steps = cam_steps[cam_steps > 0]
        if self.frame is None and cam_steps.size:
            self.frame = float(np.median(cam_steps))
            self._gap = CAMERA_GAP_FRAMES * self.frame
            self._stride = camera_stride(self.frame)
        if self._warm_lag:
            self.lag = self._measured_lag(cam, enc)
        self._new_track()
        for e in held:
            if e[0] == "e":
                self._add_encoder(*e[1:])
            else:
                self._pending.append(e[1:])

    def _measured_lag(self, cam: np.ndarray, enc: np.ndarray) -> int:
        """`TrackSet.instrument_lag` of the held samples: the median encoder period (gaps left out)
        over the median increment of the camera stretches as they are cut and read."""
        enc_steps = np.diff(enc)
        enc_steps = enc_steps[(enc_steps > 0) & (enc_steps <= self.max_gap)]
        increments = []
        if cam.size > 1 and self.frame is not None:
            cuts = np.flatnonzero(np.diff(cam) > self._gap) + 1
            for piece in np.split(cam, cuts):
                increments.append(np.diff(piece[:: self._stride]))
        inc = np.concatenate(increments) if increments else np.empty(0)
        if inc.size == 0 or enc_steps.size == 0:
            return 2
        return instrument_lag_of(float(np.median(enc_steps)), float(np.median(inc)))

    @property
    def current(self) -> RlsSnapshot | None:
        """The latest estimate, once both steps have data (None before)."""
        return self._snapshot

    # -- internals
    def _new_track(self) -> None:
        self._prev: tuple[float, float, float, float, float, float] | None = None  # t, x, y, theta, pr, pl
        # The last frame, read or not: t, theta, phi_r, phi_l.
        self._seen: tuple[float, float, float, float] | None = None
        self._frames = 0  # frames of this stretch (every `_stride`-th is read)
        self._inc: dict[int, tuple] = {}  # increments of this stretch still needed, by index
        self._count = 0  # increments seen in this stretch
        self._next = 0  # next increment to process
        self._x_buf: deque[float] = deque(maxlen=self.lag + 1)
        self._h = np.zeros(4)  # heading-offset sums: weight, theta, phi_r, phi_l
        self._first1 = self._first2 = True

    @staticmethod
    def _chain(M: np.ndarray, W: np.ndarray, last: np.ndarray | None, first: bool, lam: float) -> np.ndarray:
        """One step of _noise_structure's recursion."""
        if first:
            d = -W
            M = lam * lam * M + d @ d.T
            if last is not None:
                close = lam * last
                M = M + close @ close.T
            return M
        d = lam * last - W
        return lam * lam * M + d @ d.T

    def _sample(self, t: float, x: float, y: float, raw: float, pr: float, pl: float) -> None:
        if self._seen is not None and t - self._seen[0] > self._gap:
            self.flush()  # the camera lost the robot: no increment across the gap (increment_tracks)
        seen = self._seen
        if seen is None:
            theta = raw
        else:  # unwrapped frame by frame, as the batch unwraps every frame of a track
            pred = self.nominal.alpha_right * (pr - seen[2]) + self.nominal.alpha_left * (pl - seen[3])
            theta = seen[1] + pred + float(wrap_angle(raw - seen[1] - pred))
        self._seen = (t, theta, pr, pl)
        self._frames += 1
        if (self._frames - 1) % self._stride:
            return  # a fast camera is read every `_stride`-th frame
        prev = self._prev
        self._h = HEADING_FORGETTING * self._h + np.array([1.0, theta, pr, pl])
        self._prev = (t, x, y, theta, pr, pl)
        if prev is None:
            return
        a = np.array([pr - prev[4], pl - prev[5]])
        mid = (0.5 * (prev[4] + pr), 0.5 * (prev[5] + pl))
        self._inc[self._count] = (a, theta - prev[3], x - prev[1], y - prev[2], mid, self._h.copy(), t)
        self._count += 1
        ready = self._count - 1 - self.lag  # the increment whose 'after' instrument has just arrived
        while self._next <= ready:
            self._process(self._next, final=False)

    def _process(self, i: int, final: bool) -> None:
        lam = self.lam
        a, dtheta, dx, dy, mid, hsum, t = self._inc[i]
        sides = [self._inc[j][0] for j in (i - self.lag, i + self.lag) if 0 <= j < self._count and j != i]
        if self.lag == 0:
            sides = [a]
        self._next = i + 1
        self._inc.pop(i - self.lag, None)  # no later row needs it as an instrument
        if not sides:
            return
        z = sum(sides) / len(sides)
        self._Sza = lam * self._Sza + np.outer(z, a)
        self._Szy = lam * self._Szy + z * dtheta
        self._alpha = np.linalg.solve(self._Sza, self._Szy)
        self._w1 = lam * self._w1 + 1.0
        self._S1 = lam * self._S1 + np.array(
            [a[0] * a[0], a[0] * a[1], a[1] * a[1], a[0] * dtheta, a[1] * dtheta, dtheta * dtheta]
        )
        s = self._S1
        al_ = self._alpha
        rss1 = (
            s[5]
            - 2 * (al_[0] * s[3] + al_[1] * s[4])
            + (al_[0] * al_[0] * s[0] + 2 * al_[0] * al_[1] * s[1] + al_[1] * al_[1] * s[2])
        )
        W1 = z[:, None]
        self._M1p = self._chain(self._M1p, W1, self._last_W1, self._first1, lam)
        self._last_W1, self._first1 = W1, False
        self._rows1 += 1
        Sinv = np.linalg.inv(self._Sza)
        self._cov1 = (max(rss1, 0.0) / (2.0 * self._w1)) * Sinv @ (self._M1p + W1 @ W1.T) @ Sinv.T
        if not self._open and self._rows1 >= MIN_ROWS:
            rel = _rho_relative_std(self._alpha[None, :], self._cov1[None])[0]
            self._open = bool(rel < RHO_GATE)
        ar, al = self._alpha
        # Step-2 regressor with the alpha now in force and the heading sums at the increment's end.
        wsum, st, sr_, sl_ = hsum
        offset = (st - ar * sr_ - al * sl_) / wsum
        hm = offset + ar * mid[0] + al * mid[1]
        sinc = float(sinc_half(np.array(0.5 * (ar * a[0] + al * a[1]))))
        c, sn = math.cos(hm), math.sin(hm)
        y2 = dx * c + dy * sn
        sr = a[0] * sinc
        xr = 0.5 * (-ar / al * sr + a[1] * sinc)
        self._x_buf.append(xr)
        if not (len(self._x_buf) == self.lag + 1 and self._open):
            return
        z2 = self._x_buf[0]
        rho = -ar / al
        self._Szsr = lam * self._Szsr + z2 * 0.5 * sr
        self._Szsl = lam * self._Szsl + z2 * (xr - 0.5 * rho * sr)
        self._Szy2 = lam * self._Szy2 + z2 * y2
        szx = rho * self._Szsr + self._Szsl
        r_left = self._Szy2 / szx
        self._w2 = lam * self._w2 + 1.0
        pq_p, pq_q = 0.5 * sr, xr - 0.5 * rho * sr
        self._S2 = lam * self._S2 + np.array(
            [pq_p * pq_p, pq_q * pq_q, pq_p * pq_q, y2 * pq_p, y2 * pq_q, y2 * y2]
        )
        s2 = self._S2
        b1, b2 = r_left * rho, r_left
        rss2 = s2[5] - 2 * (b1 * s2[3] + b2 * s2[4]) + b1 * b1 * s2[0] + 2 * b1 * b2 * s2[2] + b2 * b2 * s2[1]
        W2 = (z2 * np.array([c, sn]))[None, :]
        self._M2p = float(self._chain(np.array([[self._M2p]]), W2, self._last_W2, self._first2, lam)[0, 0])
        self._last_W2, self._first2 = W2, False
        var2 = (max(rss2, 0.0) / (2.0 * self._w2)) * (self._M2p + float((W2 @ W2.T)[0, 0])) / szx**2
        drho = -r_left * self._Szsr / szx
        g = drho * _rho_gradient(self._alpha[None, :])
        values, _, cov = _params_cov(
            self._alpha[None, :], np.array([r_left]), self._cov1[None], np.array([var2]), g
        )
        snap = RlsSnapshot(t, Params.from_array(values[0]), 0.5 * (cov + cov.T))
        self._snapshot = snap
        if self.keep_history:
            self.history.append(snap)
