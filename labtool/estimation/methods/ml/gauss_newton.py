"""The white-noise fit: damped Gauss-Newton with noise levels re-estimated, its covariance, and refits.

The Jacobian is `labtool.estimation.trajectory`'s; steps are solved by its Schur complement over the
tracks' start poses. `Refit` is what cross-validation's folds reuse.
"""

from __future__ import annotations

import math

import numpy as np

from labtool.estimation.methods.ml.robust import _cost, _robust_sigma, _weight, _weights
from labtool.estimation.stats import isin_sorted
from labtool.estimation.trajectory import (
    Normal,
    TrackBlock,
    TrajectoryModel,
    normal_equations,
    with_column,
)
from labtool.kinematics.params import Params

MAX_OFFSET = 0.2  # s; a larger camera-encoder offset is a synchronisation failure, not something to fit


STEP_TOLERANCE = 0.1  # standard deviations: a step smaller than this ends the iteration ...


SIGMA_TOLERANCE = 0.002  # ... if the noise levels also changed by less than this fraction


SIGMA_AFTER = 10.0  # standard deviations: the noise levels are re-estimated after steps smaller than this


REFRESH = 0.01  # after a step that moved no parameter by this fraction, the next reuses the Jacobian


FINAL_REFRESH = 0.001  # a Jacobian from further than this (relative) is evaluated again at the end


# The Jacobian moves with the marker's offset as offset x turn / travel (about 1.5 per metre on a lab
# path), and not at all with its yaw: an offset step larger than this asks for a fresh Jacobian ...
MARKER_REFRESH = 0.005  # m


MARKER_FINAL_REFRESH = 0.0005  # m: ... and one from further than this is evaluated again at the end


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
    if not headings.size:  # positions without a heading: the heading's level is not a noise level
        return max(sigma[0] * _robust_sigma(positions), 1e-7), sigma[1]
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
        n, m = b.t.size, b.J.shape[0]
        if fx != 1.0 or ft != 1.0:
            b.J[: 2 * n] *= fx
            b.J[2 * n :] *= ft
        out.append(TrackBlock(r[start : start + m], b.J, b.n_global, b.t))
        start += m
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
            # The old Jacobian is let go before the new one is built: an hour at 120 Hz held two
            # (187 MB of the process's 590 MB peak).
            blocks = []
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
                blocks = []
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
        n, k = b.t.size, b.rows
        wr = w * b.r
        # Each sample's score: its x, y (and heading) rows summed.
        sg = (b.Jg * wr[:, None]).reshape(k, n, ng).sum(axis=0)
        sp = (b.Jp * wr[:, None]).reshape(k, n, -1).sum(axis=0)
        profiled = sg - sp @ (Hgp @ Hinv).T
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
        weights = (_weight(b.r, robust) for b in blocks)  # a block's at a time, as its column
        augmented = with_column(normal, blocks, weights, columns, 3)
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
        self._weights = weights  # rows weighted per stretch, each fold anew (a multiply): a copy doubles J

    def on(self, times: np.ndarray) -> Params:
        """The parameters refitted on the samples at `times` (runs of them within a track are stretches)."""
        ng = self._blocks[0].n_global
        S = np.zeros((ng, ng))
        rhs = np.zeros(ng)
        known = np.sort(times)
        for b, w in zip(self._blocks, self._weights, strict=True):
            n = b.t.size
            member = isin_sorted(b.t, known)
            if not member.any():
                continue
            edges = np.flatnonzero(np.diff(np.concatenate(([0], member.astype(np.int8), [0]))))
            for i0, i1 in zip(edges[::2], edges[1::2], strict=True):
                if i1 - i0 < 3:
                    continue
                # The x, y and heading rows of the stretch: three contiguous slices (views, no copy),
                # two for positions without a heading.
                m = b.J.shape[1]
                H = np.zeros((m, m))
                g = np.zeros(m)
                for k in range(b.rows):
                    rows = slice(k * n + i0, k * n + i1)
                    wj = b.J[rows] * w[rows, None]
                    H += wj.T @ b.J[rows]
                    g += wj.T @ b.r[rows]
                A = H[:ng, ng:] @ np.linalg.inv(H[ng:, ng:])
                S += H[:ng, :ng] - A @ H[ng:, :ng]
                rhs += g[:ng] - A @ g[ng:]
        dg = -np.linalg.solve(S, rhs)
        return Params(*(float(v) for v in self.z[:3] + dg[:3]))
