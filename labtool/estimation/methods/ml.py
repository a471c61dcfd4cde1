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
session, with a warning that says why.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from labtool.estimation.identifiability import MARKER_OFFSET_STD, MARKER_YAW_STD, SLIP_VISIBLE
from labtool.estimation.quantisation import encoder_covariance
from labtool.estimation.result import Estimate, MarkerEstimate
from labtool.estimation.stats import isin_sorted, mad_sigma, median, symmetric
from labtool.estimation.tracks import Track, TrackSet, windows
from labtool.estimation.trajectory import (
    NO_MARKER,
    Normal,
    TrackBlock,
    TrajectoryModel,
    normal_equations,
    unweighted,
    with_column,
)
from labtool.kinematics.marker import MarkerMount
from labtool.kinematics.params import Params

HUBER_SCALE = 3.0
MAX_OFFSET = 0.2  # s; a larger camera-encoder offset is a synchronisation failure, not something to fit
CORRELATED = 0.3  # lag-1 autocorrelation of position residuals above which white-noise errors are not trusted
LONG_LAG = 1.0  # s; residuals still correlated (> LONG_RANGE) this far apart: slip or a camera error
LONG_RANGE = 0.1
STEP_TOLERANCE = 0.1  # standard deviations: a step smaller than this ends the iteration ...
SIGMA_TOLERANCE = 0.002  # ... if the noise levels also changed by less than this fraction
SIGMA_AFTER = 10.0  # standard deviations: the noise levels are re-estimated after steps smaller than this
REFRESH = 0.01  # after a step that moved no parameter by this fraction, the next reuses the Jacobian
FINAL_REFRESH = 0.001  # a Jacobian from further than this (relative) is evaluated again at the end
PROBE_POSES = 2000  # camera samples the starts are compared on (_probe_windows)
PROBE_WINDOWS = 4  # stretches of a long session the starts are compared on ...
PROBE_SECONDS = 30.0  # ... each this long
DISTINCT = 3.0  # starts whose minima differ by more than this many standard deviations are reported
# The Jacobian moves with the marker's offset as offset x turn / travel (about 1.5 per metre on a lab
# path), and not at all with its yaw: an offset step larger than this asks for a fresh Jacobian ...
MARKER_REFRESH = 0.005  # m
MARKER_FINAL_REFRESH = 0.0005  # m: ... and one from further than this is evaluated again at the end
# s: a track longer than 1.5 times this is fitted in windows of about this length, each with its own
# start pose. Each encoder reading's rounding turns the arcs either side of it, and the positions
# after it all move by a few micrometres: a random walk that outgrows a white-noise standard
# deviation shrinking as 1/sqrt(T) (`labtool simulate`'s hour: ml 6-7 sigma off, all three by one
# scale; the same world read by encoders 100 times finer, 1.2 sigma). Windows stop the walk, and
# cost 100 s sessions nothing (docs/estimation.md, "Encoder rounding on long sessions").
ROUNDING_WINDOW = 120.0


@dataclass
class MLOptions:
    time_offset: bool | None = None  # None: fit it and keep it only if significant
    robust: bool = True  # Huber loss at 3 sigma
    max_iter: int = 40  # Gauss-Newton steps per pass
    covariance: bool = True  # False: the point estimate only (cross-validation folds)
    one_step: bool = False  # a single Gauss-Newton step from the start, unchecked (start already near)
    starts: tuple[tuple[str, Params], ...] = ()  # further starts (name, params): the lowest cost is kept
    marker: bool | None = None  # fit the marker's pose: None, where the data identify it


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


def _weights(blocks: list[TrackBlock], robust: bool) -> list[np.ndarray]:
    return [_huber_weights(b.r) if robust else np.ones_like(b.r) for b in blocks]


def _apply(model: TrajectoryModel, z: np.ndarray, dg: np.ndarray, dp: list[np.ndarray]) -> np.ndarray:
    out = z + np.concatenate([dg, *dp])
    if model.offset:
        out[3] = float(np.clip(out[3], -MAX_OFFSET, MAX_OFFSET))
    return out


def _rescale(
    model: TrajectoryModel, r: np.ndarray, old: tuple[float, float], new: tuple[float, float]
) -> np.ndarray:
    """The stacked residuals scaled by noise levels `old`, scaled by `new` instead."""
    out = r * (old[0] / new[0])
    for rows in model.heading_rows():
        out[rows] = r[rows] * (old[1] / new[1])
    return out


def _noise_levels(model: TrajectoryModel, r: np.ndarray, sigma: tuple[float, float]) -> tuple[float, float]:
    """The noise levels (position, heading) the residuals `r`, scaled by `sigma`, show."""
    positions, headings = model.split(r)
    return max(sigma[0] * _robust_sigma(positions), 1e-7), max(sigma[1] * _robust_sigma(headings), 1e-6)


def _with_residuals(
    blocks: list[TrackBlock], r: np.ndarray, j_sigma: tuple[float, float], sigma: tuple[float, float]
) -> list[TrackBlock]:
    """The blocks with the residuals `r` (stacked, scaled by `sigma`) and their Jacobians rescaled to it.

    Near the optimum the Jacobian hardly changes from one step to the next, so a
    step may reuse the last one with fresh residuals: the cost of an iteration
    is then one dead reckoning instead of a Jacobian. The Jacobians are rescaled
    in place (an hour's is 15 MB): `_fit`, the only caller, drops the old blocks.
    """
    out, start = [], 0
    fx, ft = j_sigma[0] / sigma[0], j_sigma[1] / sigma[1]
    for b in blocks:
        n = b.t.size
        if fx != 1.0 or ft != 1.0:
            b.J[: 2 * n] *= fx
            b.J[2 * n :] *= ft
        out.append(TrackBlock(r[start : start + 3 * n], b.J, b.n_global, b.t))
        start += 3 * n
    return out


def _fit(
    model: TrajectoryModel,
    z: np.ndarray,
    sigma: tuple[float, float],
    robust: bool,
    max_iter: int = 40,
    update_sigma: bool = True,
) -> tuple[np.ndarray, tuple[float, float], int, list[TrackBlock]]:
    """Damped Gauss-Newton, reweighted for the Huber loss, with the noise levels re-estimated as it goes.

    A good start (paper) makes this converge in a handful of steps; each costs
    a Schur-reduced solve and, while the steps move a parameter by more than 1 %,
    one Jacobian (otherwise the last one serves, with fresh residuals), which
    is what lets an hour of data fit in a fraction of a second. After each
    accepted step the noise levels are re-estimated from the residuals (the
    weights only set the balance of positions and headings). Iteration stops
    when no global parameter moved by more than 10 % of its standard deviation
    in the last step (Gauss-Newton converging fast, what is left is far
    smaller) and the noise levels by less than 0.2 % (the reported standard
    deviations are proportional to them). Returns the parameters, the
    noise levels, the iterations and the blocks at the end (their Jacobian
    from parameters within 0.1 % of the end).
    """
    r = model.residuals(z, sigma)
    cost = _cost(r, robust)
    lam = 0.0
    blocks: list[TrackBlock] = []
    j_sigma, z_j = sigma, z
    fresh = True
    it = 0
    while it < max_iter:
        it += 1
        if fresh:
            blocks, j_sigma, z_j = model.blocks(z, sigma), sigma, z
        else:
            blocks, j_sigma = _with_residuals(blocks, r, j_sigma, sigma), sigma
        weights = _weights(blocks, robust)
        while True:
            normal = normal_equations(blocks, weights, lam)
            dg, dp = normal.step(lam)
            z_new = _apply(model, z, dg, dp)
            r_new = model.residuals(z_new, sigma)
            cost_new = _cost(r_new, robust)
            if np.isfinite(cost_new) and cost_new <= cost * (1 + 1e-12) and np.all(z_new[:3] > 0):
                break
            if not fresh:  # a stale Jacobian failed: take a fresh one before damping
                break
            lam = max(10.0 * lam, 1e-6)
            if lam > 1e8:
                return z, sigma, it, _with_residuals(blocks, r, j_sigma, sigma)
        if not fresh and not (np.isfinite(cost_new) and cost_new <= cost * (1 + 1e-12)):
            fresh = True
            continue
        lam = 0.0 if lam <= 1e-6 else lam / 10.0
        z, r, cost = z_new, r_new, cost_new
        std = np.sqrt(np.clip(np.diag(np.linalg.pinv(normal.S)), 0.0, None))
        moved = np.abs(dg) / np.maximum(std, 1e-300)
        # The noise levels are re-estimated only near the optimum: residuals far from it hold the
        # parameters' error, and weights changed on them send the next steps astray.
        change = 0.0 if not update_sigma else math.inf
        if update_sigma and np.all(moved <= SIGMA_AFTER):
            new = _noise_levels(model, r, sigma)
            change = max(abs(new[0] / sigma[0] - 1), abs(new[1] / sigma[1] - 1))
            r = _rescale(model, r, sigma, new)
            cost = _cost(r, robust)
            sigma = new
        if np.all(moved <= STEP_TOLERANCE) and change < SIGMA_TOLERANCE:
            # The covariance and the cross-validation refits want the Jacobian at the optimum.
            if _stale(model, z - z_j, z, FINAL_REFRESH, MARKER_FINAL_REFRESH):
                return z, sigma, it, model.blocks(z, sigma)
            return z, sigma, it, _with_residuals(blocks, r, j_sigma, sigma)
        # The Jacobian changes with the parameters in proportion to them, not to their std.
        fresh = _stale(model, dg, z, REFRESH, MARKER_REFRESH)
    return z, sigma, max_iter, _with_residuals(blocks, r, j_sigma, sigma)


def _stale(model: TrajectoryModel, dz: np.ndarray, z: np.ndarray, relative: float, marker: float) -> bool:
    """Has the Jacobian moved? The radii and wheelbase by `relative` of themselves, the marker's offset
    by `marker` metres (its yaw shifts the headings only, which the Jacobian does not see)."""
    if np.any(np.abs(dz[:3]) > relative * np.abs(z[:3])):
        return True
    offset = dz[model.marker_slice][:2]
    return bool(model.marker and np.any(np.abs(offset) > marker))


def _batch_means_covariance(
    blocks: list[TrackBlock], weights: list[np.ndarray], normal: Normal, cov: np.ndarray, block_s: float = 5.0
) -> np.ndarray:
    """Sandwich covariance with scores summed over blocks of `block_s` seconds (short-range correlation).

    Each sample's score on the global parameters is profiled against its
    track's pose parameters, so the nuisance poses do not absorb it twice.
    """
    ng = cov.shape[0]
    omega = np.zeros((ng, ng))
    for b, w, Hgp, Hinv in zip(blocks, weights, normal.Hgp, normal.Hpp_inv, strict=True):
        n = b.t.size
        wr = w * b.r
        sg = b.Jg * wr[:, None]
        sp = b.Jp * wr[:, None]
        profiled = (sg[:n] + sg[n : 2 * n] + sg[2 * n :]) - (sp[:n] + sp[n : 2 * n] + sp[2 * n :]) @ (
            Hgp @ Hinv
        ).T
        block = np.floor((b.t - b.t[0]) / block_s).astype(int)
        sums = np.zeros((int(block.max()) + 1, ng))
        np.add.at(sums, block, profiled)
        omega += sums.T @ sums
    return cov @ omega @ cov


def _offset_test(
    model: TrajectoryModel,
    z: np.ndarray,
    sigma: tuple[float, float],
    blocks: list[TrackBlock],
    robust: bool,
    normal: Normal | None = None,
) -> tuple[float, float]:
    """One Gauss-Newton step in the time offset from the fit without it: (offset, its std).

    The fit's own blocks at z gain the offset column, so the test costs one
    dead reckoning, not a Jacobian; given the fit's weighted normal equations
    (`normal`), not even a J' W J. (Under slip the white-noise std makes slip look like a
    significant offset: `labtool.estimation.slip.estimate` judges it again.)
    """
    columns = model.offset_columns(z, sigma)
    if normal is not None:
        augmented = with_column(normal, blocks, _weights(blocks, robust), columns, 3)
        dg, _ = augmented.step()
        cov = np.linalg.pinv(augmented.S)
        return float(dg[3]), float(math.sqrt(max(cov[3, 3], 0.0)))
    probe = [
        TrackBlock(b.r, np.insert(b.J, 3, col, axis=1), b.n_global + 1, b.t)
        for b, col in zip(blocks, columns, strict=True)
    ]
    weights = _weights(probe, robust)
    normal = normal_equations(probe, weights)
    dg, _ = normal.step()
    cov = np.linalg.pinv(normal.S)
    return float(dg[3]), float(math.sqrt(max(cov[3, 3], 0.0)))


class Refit:
    """One Gauss-Newton step from the fit to a subset of its samples, each stretch with its own start pose.

    Cross-validation refits ml on all but one time block. Profiled against
    the start pose of each stretch, a sample's information and score do not
    depend on where its stretch starts (moving the start is a rigid motion,
    which the pose columns span), so the information of any stretch comes
    from the fit's own Jacobian rows: a refit costs a few milliseconds instead
    of a new Jacobian, and to first order it is the one-step estimate a new
    fit from the optimum would give.
    """

    def __init__(self, z: np.ndarray, blocks: list[TrackBlock], weights: list[np.ndarray]) -> None:
        self.z = z
        self._blocks = blocks
        self._wj = [b.J * w[:, None] for b, w in zip(blocks, weights, strict=True)]

    def on(self, times: np.ndarray) -> Params:
        """The parameters refitted on the samples at `times` (runs of them within a track are stretches)."""
        ng = self._blocks[0].n_global
        S = np.zeros((ng, ng))
        rhs = np.zeros(ng)
        known = np.sort(times)
        for b, wj in zip(self._blocks, self._wj, strict=True):
            n = b.t.size
            member = isin_sorted(b.t, known)
            if not member.any():
                continue
            edges = np.flatnonzero(np.diff(np.concatenate(([0], member.astype(np.int8), [0]))))
            for i0, i1 in zip(edges[::2], edges[1::2], strict=True):
                if i1 - i0 < 3:
                    continue
                # The x, y and heading rows of the stretch: three contiguous slices (views, no copy).
                H = np.zeros((wj.shape[1], wj.shape[1]))
                g = np.zeros(wj.shape[1])
                for k in range(3):
                    rows = slice(k * n + i0, k * n + i1)
                    H += wj[rows].T @ b.J[rows]
                    g += wj[rows].T @ b.r[rows]
                A = H[:ng, ng:] @ np.linalg.inv(H[ng:, ng:])
                S += H[:ng, :ng] - A @ H[ng:, :ng]
                rhs += g[:ng] - A @ g[ng:]
        dg = -np.linalg.solve(S, rhs)
        return Params(*(float(v) for v in self.z[:3] + dg[:3]))


@dataclass
class _Start:
    name: str
    params: Params
    z: np.ndarray | None = None
    sigma: tuple[float, float] = (0.0, 0.0)
    cost: float = math.inf
    iterations: int = 0


def _decimated(tracks: list, stride: int) -> list:
    """Every `stride`-th camera sample, with the wheel angles at those samples as the only encoder grid.

    Dead-reckoning arcs between decimated samples are coarser than the encoder
    grid, which is good enough to tell which minimum a start falls into and
    makes the probe cost proportional to its samples, not to the encoder rows.
    """
    if stride <= 1:
        return tracks
    out = []
    for t in tracks:
        keep = np.zeros(len(t), dtype=bool)
        keep[::stride] = True
        keep[-1] = True
        c = t.cut(keep)
        out.append(Track(c.phase, c.t, c.phi_r, c.phi_l, c.t, c.x, c.y, c.theta, c.phi_r, c.phi_l))
    return out


def _probe_windows(tracks: list[Track]) -> list[Track]:
    """A long session's probe: PROBE_WINDOWS stretches of PROBE_SECONDS spread over it, each its own
    track on the whole encoder grid, their camera samples thinned to PROBE_POSES in all.

    Which minimum a start falls into shows on a few minutes of data; an hour dead-reckoned from
    nominal values 2 % off drifts by radians, and Gauss-Newton from there shrank the whole path
    to a tenth (a minimum of far higher cost that was reported as a rival), while arcs between
    every k-th sample bent the probe's own minima 15 % off the truth. Short sessions are their
    own probe (the same list).
    """
    n = sum(len(t) for t in tracks)
    if n <= PROBE_POSES:
        return tracks
    total = sum(t.duration for t in tracks)
    out: list[Track] = []
    start = 0.0  # the session's time, counted along its tracks
    centres = [(k + 0.5) * total / PROBE_WINDOWS for k in range(PROBE_WINDOWS)]
    for t in tracks:
        for c in centres:
            if start <= c < start + t.duration:
                mid = float(t.t[0]) + c - start
                window = t.between(mid - PROBE_SECONDS / 2, mid + PROBE_SECONDS / 2)
                if window is not None:
                    out.append(window)
        start += t.duration
    kept = sum(len(w) for w in out)
    if kept < PROBE_POSES / 4:  # too broken up to take windows from: every k-th sample
        stride = max(1, math.ceil(n / PROBE_POSES))
        return [t.cut(slice(None, None, stride)) for t in tracks if len(t) >= 3 * stride]
    stride = max(1, math.ceil(kept / PROBE_POSES))
    return [w.cut(slice(None, None, stride)) for w in out] if stride > 1 else out


def _best_start(
    tracks: list,
    starts: list[_Start],
    sigma: tuple[float, float],
    robust: bool,
    max_iter: int,
    marker: bool = False,
) -> tuple[_Start, TrajectoryModel, list[str]]:
    """Each start fitted on every k-th camera sample; the lowest robust cost at a common noise level wins.

    Gauss-Newton from one start can end in a wrong minimum (a start spoilt by bad
    frames went to r_right = 2 mm from paper while nominal reached the truth), and
    nothing in one run shows it. Minima are compared on a decimated model so that
    an hour of data costs no more than a hundred seconds; the winner is then
    polished on all the data. Returns the winner, the probe model and warnings.
    """
    # Which minimum a start falls into does not hang on a marker a few millimetres off: the probe fits
    # the marker only when it is the whole model (its optimum is then the answer).
    windows = _probe_windows(tracks)
    probe = TrajectoryModel(windows, marker=marker and windows is tracks)
    for st in starts:
        try:
            z0 = probe.pack(st.params, probe.initial_poses(st.params), 0.0)
            st.z, st.sigma, st.iterations, _ = _fit(probe, z0, sigma, robust, max_iter)
        except (ValueError, np.linalg.LinAlgError, FloatingPointError):
            st.z = None
    done = [st for st in starts if st.z is not None and np.all(np.isfinite(st.z))]
    if not done:
        raise ValueError("no start of the joint fit converged")
    common = (min(st.sigma[0] for st in done), min(st.sigma[1] for st in done))
    for st in done:
        st.cost = _cost(probe.residuals(st.z, common), robust)
    best = min(done, key=lambda st: st.cost)
    assert best.z is not None
    blocks = probe.blocks(best.z, common)
    std = np.sqrt(
        np.clip(np.diag(np.linalg.pinv(normal_equations(blocks, _weights(blocks, robust)).S))[:3], 0, None)
    )
    warnings = []
    for st in done:
        assert st.z is not None
        gap = np.abs(st.z[:3] - best.z[:3]) / np.maximum(std, 1e-300)
        if st is not best and gap.max() > DISTINCT:
            warnings.append(
                f"ml started from {st.name} ends in another minimum ({_mm(st.z[:3])}, {gap.max():.0f} sigma "
                f"away, a higher cost) than from {best.name} ({_mm(best.z[:3])}); the lowest cost was kept: "
                "look for wild frames or a start far from the truth"
            )
    return best, probe, warnings


def _mm(v: np.ndarray) -> str:
    return ", ".join(f"{x * 1000:.3f}" for x in v) + " mm"


def _start(
    model: TrajectoryModel,
    tracks: list,
    start: Estimate,
    options: MLOptions,
    sigma: tuple[float, float],
    warnings: list[str],
    tried: list[dict[str, Any]],
) -> tuple[np.ndarray, tuple[float, float], int, list[TrackBlock] | None]:
    """The fit from the best of the starts (see `_best_start`); (z, sigma, iterations, blocks at z).

    `tried` gets each start's name, its probe cost and whether it won (`diagnostics.starts`), so that
    a reader can see the starts were compared. With the time offset fitted too the probe compares
    the starts without it (a few milliseconds do not move a minimum), and the polish fits it.
    """
    robust = options.robust
    starts = [_Start(start.method, start.params)]
    for name, params in options.starts:
        if params.is_physical() and all(np.any(params.as_array() != st.params.as_array()) for st in starts):
            starts.append(_Start(name, params))
    params = start.params
    if len(starts) > 1:
        best, probe, notes = _best_start(tracks, starts, sigma, robust, options.max_iter, model.marker)
        warnings.extend(notes)
        tried.extend(
            {
                "start": st.name,
                "cost": st.cost if math.isfinite(st.cost) else None,
                "params": None if st.z is None else [float(v) for v in st.z[:3]],
                "won": st is best,
            }
            for st in starts
        )
        whole = not model.offset and len(probe.tracks) == len(model.tracks)
        if whole and sum(len(t) for t in probe.tracks) == sum(len(t) for t in model.tracks):
            return best.z, best.sigma, best.iterations, None  # the probe was the whole model
        # Polished from the winning start itself, with its noise levels (the probe's per-window start
        # poses are not the whole model's).
        params = best.params
    # The marker from where paper's linear step 2 put it, when the polish starts from paper.
    m0 = NO_MARKER
    if model.marker and start.marker is not None and start.marker.estimated and params == start.params:
        m0 = start.marker.correction
    z = model.pack(params, model.initial_poses(params, 0.0, m0), 0.0, m0)
    return _fit(model, z, sigma, robust, options.max_iter)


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
    model = TrajectoryModel(whole, offset=bool(options.time_offset), marker=marker)
    if options.time_offset:
        model = TrajectoryModel(whole, offset=True, max_offset=MAX_OFFSET, marker=marker)
    if not model.tracks:
        raise ValueError("no track is long enough for the joint fit")
    tried: list[dict[str, Any]] = []
    z, sigma, iterations, blocks = _start(model, whole, start, options, sigma, warnings, tried)
    if len(tracks) > len(whole):
        model, z, sigma, more, blocks = _in_windows(model, z, sigma, tracks, options)
        iterations += more
    if not options.covariance:
        params, _, _ = model.unpack(z)
        est = Estimate("ml", params, np.full((3, 3), np.nan), {"iterations": iterations, "starts": tried})
        est.marker = MarkerEstimate(trackset.marker, model.marker_of(z), estimated=marker, note=note)
        return est
    fit = _time_offset(_Fit(model, z, sigma, iterations, {}, blocks), tracks, options)
    est = _result(fit, robust, warnings, configured=trackset.marker, note=note, tick=trackset.tick)
    if est.diagnostics["slip_like"] or trackset.pose_source.odometry_like:  # a drifting source: its model
        from labtool.estimation.slip.estimate import with_slip  # scipy: on first use only

        causes = _correlation_causes(sigma[0], _tick_travel(trackset.tick, est.params))
        est = with_slip(trackset, est, time_offset=options.time_offset, causes=causes)
    else:
        _slip_unseen(model.tracks, est)
    est.diagnostics["starts"] = tried or est.diagnostics.get("starts") or []
    return est


def _in_windows(
    model: TrajectoryModel, z: np.ndarray, sigma: tuple[float, float], tracks: list[Track], options: MLOptions
) -> tuple[TrajectoryModel, np.ndarray, tuple[float, float], int, list[TrackBlock]]:
    """The whole-track fit polished on ROUNDING_WINDOW windows, each with its own start pose.

    The starts and the first steps are taken on whole tracks, whose few pose blocks cost the least
    (an hour in 30 windows makes every evaluation 30 small ones); from that optimum, a few
    milliseconds of the encoders' rounding away, the windowed fit takes two or three steps."""
    params, delta, _ = model.unpack(z)
    marker = model.marker_of(z)
    windowed = TrajectoryModel(
        tracks, offset=model.offset, max_offset=MAX_OFFSET if model.offset else 0.0, marker=model.marker
    )
    zw = windowed.pack(params, windowed.initial_poses(params, delta, marker), delta, marker)
    zw, sigma, it, blocks = _fit(windowed, zw, sigma, options.robust, options.max_iter)
    return windowed, zw, sigma, it, blocks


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


def _marker_choice(
    tracks: list[Track],
    params: Params,
    sigma: tuple[float, float],
    options: MLOptions,
    configured: MarkerMount,
) -> tuple[bool, str]:
    """Fit the marker's pose? As asked, else where the data pin it down; and the sentence when not.

    The marker's information is that of a decimated model at the start, scaled to all the
    samples (information grows with them): a few milliseconds whatever the session's length.
    A path that does not turn leaves the offset to the start pose, and one curvature leaves
    the lateral offset to the radii.
    """
    if options.marker is not None:
        assumed = f"ml assumes the configured marker ({configured.describe()}), as asked"
        return options.marker, "" if options.marker else assumed
    n = sum(len(t) for t in tracks)
    probe = TrajectoryModel(_decimated(tracks, max(1, math.ceil(n / PROBE_POSES))), marker=True)
    if len(probe.tracks) < len(tracks):  # short windows: decimating them would drop them
        probe = TrajectoryModel(tracks, marker=True)
    if not probe.tracks:
        return False, ""
    try:
        z = probe.pack(params, probe.initial_poses(params))
        info = normal_equations(probe.blocks(z, sigma)).S
        cov = np.linalg.pinv(info) * sum(len(t) for t in probe.tracks) / n
    except (ValueError, np.linalg.LinAlgError):
        return False, ""
    std = np.sqrt(np.clip(np.diag(cov)[probe.marker_slice], 0.0, None))
    if std[0] <= MARKER_OFFSET_STD and std[1] <= MARKER_OFFSET_STD and std[2] <= MARKER_YAW_STD:
        return True, ""
    offset = max(std[0], std[1])
    return False, (
        "the path does not turn enough to tell the marker's offset from the axle from the wheel radii "
        f"(it would be known to ± {offset * 1000:.1f} mm): ml assumes the configured marker "
        f"({configured.describe()}); turns both ways, as on the generic or figure8 path, identify it"
    )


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
) -> Estimate:
    """Covariance (the white-noise information's inverse plus what the encoders' rounding of `tick`
    radians adds), CRLB and diagnostics at z."""
    model, z, sigma, iterations, offset_info = fit.model, fit.z, fit.sigma, fit.iterations, fit.offset
    blocks = fit.blocks if fit.blocks is not None else model.blocks(z, sigma)
    weights = _weights(blocks, robust)
    normal = fit.normal if fit.normal is not None else normal_equations(blocks, weights)
    white = symmetric(np.linalg.pinv(normal.S))
    cov_g = white
    if tick > 0:
        # The encoders' rounding within each window: a few percent of the white-noise variance on a
        # 100 s session, a fifth of it on an hour's windows (`labtool.estimation.quantisation`).
        cov_g = white + encoder_covariance(
            model, z, sigma, tick, blocks=blocks, weights=weights, normal=normal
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
        symmetric(cov_g[ms, ms]) if model.marker else None,
        symmetric(crlb_all[ms, ms]) if model.marker else None,
        estimated=model.marker,
        note=note,
    )
    outliers = float(np.mean(np.concatenate(weights) < 1.0))
    if outliers > 0.05:
        warnings.append(
            f"{outliers * 100:.0f} % of the camera samples are more than 3 sigma from the fitted trajectory; "
            "look for reflections, a lost marker or wheel slip"
        )
    allraw = np.vstack(raw)
    diagnostics = {
        "sigma_xy": sigma[0],
        "sigma_theta": sigma[1],
        "iterations": iterations,
        "tracks": len(model.tracks),
        "n_poses": sum(len(t) for t in model.tracks),
        "outlier_fraction": outliers,
        "lag1_xy": rho_xy,
        "lag1_theta": rho_th,
        "serially_correlated": serial,
        "long_range_correlation": far,
        "slip_like": bool(serial and far > LONG_RANGE and not ticks),
        "model": "white camera noise",
        "covariance": "inverse information",
        "residual_rms_xy": float(np.sqrt(np.mean(allraw[:, :2] ** 2))),
        "residual_rms_theta": float(np.sqrt(np.mean(allraw[:, 2] ** 2))),
        "robust_loss": "huber" if robust else "none",
        "crlb_cov": symmetric(crlb).tolist(),
        "marker_fitted": model.marker,
        "warnings": warnings,
    }
    extra = {
        "sigma_xy": sigma[0],
        "sigma_theta": sigma[1],
        "time_offset": float(z[3]) if model.offset else 0.0,
        "time_offset_fitted": bool(offset_info["fitted"]),
        "time_offset_probe": offset_info["value"],
        "time_offset_std": offset_info["std"],
    }
    return Estimate("ml", params, symmetric(cov), diagnostics, extra, Refit(z, blocks, weights), marker)


# --------------------------------------------------------------------------- several sessions, one robot


@dataclass
class _Part:
    """One session of a pooled fit: its own model (start poses, marker, time offset), noise and fit."""

    name: str
    model: TrajectoryModel
    z: np.ndarray
    sigma: tuple[float, float]
    own: Estimate
    configured: MarkerMount


def _part(name: str, trackset: TrackSet, own: Estimate, params: Params) -> _Part:
    """The session's model as its own fit left it (time offset, marker), started at `params`."""
    offset = bool(own.extra.get("time_offset_fitted"))
    marker = own.marker is not None and own.marker.estimated
    model = TrajectoryModel(
        windows(trackset.tracks, ROUNDING_WINDOW),
        offset=offset,
        max_offset=MAX_OFFSET if offset else 0.0,
        marker=marker,
    )
    if not model.tracks:
        raise ValueError(f"session {name} has no track long enough for the joint fit")
    delta = float(own.extra.get("time_offset") or 0.0)
    m0 = own.marker.correction if (marker and own.marker is not None) else NO_MARKER
    z = model.pack(params, model.initial_poses(params, delta, m0), delta, m0)
    sigma = (float(own.extra["sigma_xy"]), float(own.extra["sigma_theta"]))
    return _Part(name, model, z, sigma, own, trackset.marker)


def _reduced(normals: list[Normal]) -> tuple[np.ndarray, np.ndarray]:
    """The sessions' normal equations summed over the shared parameters, each one's own profiled out."""
    S, rhs = np.zeros((3, 3)), np.zeros(3)
    for nm in normals:
        Sss, Ssn, Snn, rs, rn = nm.split(3)
        if Snn.size:
            A = Ssn @ np.linalg.inv(Snn)
            Sss, rs = Sss - A @ Ssn.T, rs - A @ rn
        S += Sss
        rhs += rs
    return S, rhs


def _pooled_step(
    normals: list[Normal], S: np.ndarray, rhs: np.ndarray, lam: float
) -> tuple[np.ndarray, list[tuple[np.ndarray, list[np.ndarray]]]]:
    """The shared step, then each session's own global and pose steps by back-substitution."""
    d = np.sqrt(np.clip(np.diag(S), 1e-300, None))
    dp = -np.linalg.solve(S / np.outer(d, d) + lam * np.eye(3), rhs / d) / d
    out = []
    for nm in normals:
        _, Ssn, Snn, _, rn = nm.split(3)
        dn = -np.linalg.solve(Snn, rn + Ssn.T @ dp) if Snn.size else np.empty(0)
        dg = np.concatenate([dp, dn])
        out.append((dg, nm.back(dg)))
    return dp, out


def _pooled_cost(parts: list[_Part], zs: list[np.ndarray], robust: bool) -> float:
    return sum(_cost(p.model.residuals(z, p.sigma), robust) for p, z in zip(parts, zs, strict=True))


def _pooled_fit(parts: list[_Part], robust: bool, max_iter: int) -> int:
    """Damped Gauss-Newton over all the sessions at once, each with its own noise levels (re-estimated
    near the optimum, as `_fit` does); the parts' z and sigma are updated in place. Returns the iterations.
    """
    cost = _pooled_cost(parts, [p.z for p in parts], robust)
    lam = 0.0
    for it in range(1, max_iter + 1):
        blocks = [p.model.blocks(p.z, p.sigma) for p in parts]
        weights = [_weights(b, robust) for b in blocks]
        while True:
            normals = [normal_equations(b, w, lam) for b, w in zip(blocks, weights, strict=True)]
            S, rhs = _reduced(normals)
            dp, steps = _pooled_step(normals, S, rhs, lam)
            z_new = [_apply(p.model, p.z, dg, dpose) for p, (dg, dpose) in zip(parts, steps, strict=True)]
            cost_new = _pooled_cost(parts, z_new, robust)
            if math.isfinite(cost_new) and cost_new <= cost * (1 + 1e-12) and np.all(z_new[0][:3] > 0):
                break
            lam = max(10.0 * lam, 1e-6)
            if lam > 1e8:
                return it
        lam = 0.0 if lam <= 1e-6 else lam / 10.0
        for p, z in zip(parts, z_new, strict=True):
            p.z = z
        moved = np.abs(dp) / np.maximum(np.sqrt(np.clip(np.diag(np.linalg.pinv(S)), 0.0, None)), 1e-300)
        change = math.inf
        if np.all(moved <= SIGMA_AFTER):
            change = 0.0
            for p in parts:
                new = _noise_levels(p.model, p.model.residuals(p.z, p.sigma), p.sigma)
                change = max(change, abs(new[0] / p.sigma[0] - 1), abs(new[1] / p.sigma[1] - 1))
                p.sigma = new
        cost = _pooled_cost(parts, [p.z for p in parts], robust)
        if np.all(moved <= STEP_TOLERANCE) and change < SIGMA_TOLERANCE:
            return it
    return max_iter


def estimate_pooled(
    sessions: list[tuple[str, TrackSet, Estimate]], options: MLOptions | None = None
) -> Estimate:
    """One robot's three parameters from several sessions, each with its own start poses, time base,
    camera, marker and noise: the joint maximum-likelihood fit, started from the inverse-covariance
    mean of the sessions' own fits (`sessions`: name, tracks, that session's ml estimate).

    Only the radii and wheelbase are shared; each session's marker pose and time offset are fitted
    as its own fit chose (a marker may be remounted, a camera moved). The covariance is a sandwich
    over the sessions -- (sum A)^-1 (sum A C A) (sum A)^-1 with A a session's profiled information
    and C its own honest covariance -- so a session whose own fit needed a jackknife (slip) keeps it;
    for white noise it is the inverse of the summed information. The CRLB is that of all the data.
    """
    options = options or MLOptions()
    if not sessions:
        raise ValueError("no session to pool")
    infos = [np.linalg.pinv(est.cov) for _, _, est in sessions]
    start = np.linalg.solve(
        sum(infos), sum(i @ est.params.as_array() for i, (_, _, est) in zip(infos, sessions, strict=True))
    )
    params0 = Params(*(float(v) for v in start))
    if not params0.is_physical():
        params0 = sessions[0][2].params
    parts = [_part(name, ts, est, params0) for name, ts, est in sessions]
    iterations = _pooled_fit(parts, options.robust, options.max_iter)
    blocks = [p.model.blocks(p.z, p.sigma) for p in parts]
    weights = [_weights(b, options.robust) for b in blocks]
    normals = [normal_equations(b, w) for b, w in zip(blocks, weights, strict=True)]
    bare = [normal_equations(b) for b in blocks]
    shares = [_reduced([nm])[0] for nm in normals]
    A_inv = np.linalg.pinv(sum(shares))
    omega = sum(a @ p.own.cov @ a for a, p in zip(shares, parts, strict=True))
    cov = symmetric(A_inv @ omega @ A_inv)
    crlb = symmetric(np.linalg.pinv(_reduced(bare)[0]))
    params, _, _ = parts[0].model.unpack(parts[0].z)
    markers: dict[str, MarkerEstimate] = {}
    for p, nm, nb in zip(parts, normals, bare, strict=True):
        markers[p.name] = _pooled_marker(p, nm, nb, cov, crlb)
    diagnostics = {
        "sessions": [p.name for p in parts],
        "iterations": iterations,
        "sigma_xy": {p.name: p.sigma[0] for p in parts},
        "sigma_theta": {p.name: p.sigma[1] for p in parts},
        "tracks": sum(len(p.model.tracks) for p in parts),
        "n_poses": sum(sum(len(t) for t in p.model.tracks) for p in parts),
        "covariance": "sandwich of the sessions' own covariances",
        "crlb_cov": crlb.tolist(),
        "warnings": [],
    }
    extra = {"marker": {name: m.to_json() for name, m in markers.items()}}
    return Estimate("ml", params, cov, diagnostics, extra)


def _pooled_marker(
    p: _Part, weighted: Normal, bare: Normal, cov: np.ndarray, crlb: np.ndarray
) -> MarkerEstimate:
    """A session's marker pose in the pooled fit, its covariance with the shared parameters' carried."""
    if not p.model.marker:
        note = p.own.marker.note if p.own.marker is not None else ""
        return MarkerEstimate(p.configured, note=note)
    ms = slice(p.model.marker_slice.start - 3, p.model.marker_slice.stop - 3)
    out = []
    for nm, c in ((weighted, cov), (bare, crlb)):
        _, Ssn, Snn, _, _ = nm.split(3)
        n_inv = np.linalg.inv(Snn)
        B = n_inv @ Ssn.T
        out.append(symmetric((n_inv + B @ c @ B.T)[ms, ms]))
    return MarkerEstimate(p.configured, p.model.marker_of(p.z), out[0], out[1], estimated=True)
