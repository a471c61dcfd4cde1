"""Gauss-Newton on the pose graph: block-tridiagonal normal equations, solved in O(n) by LAPACK.

Each pose appears in its own pose factor and in the odometry factors on either side, so the poses'
information is block tridiagonal (3x3 blocks): a band of half-width 5, whose Cholesky factor
`scipy.linalg.cholesky_banded` computes in linear time and memory. The global parameters (the radii
and wheelbase, the marker) touch every pose; they are reduced by a Schur complement over each
track's band, as `labtool.estimation.trajectory.Normal` does for the white-noise model's pose
blocks. The same factor gives log det of the poses' information, which is what integrating the
poses out of the likelihood costs: the marginal likelihood of the noise levels
(`TrackSystem.neg2_log_likelihood`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import blas, cho_solve_banded, cholesky_banded

from labtool.estimation.slip.factors import (
    Linearised,
    Noise,
    Odometry,
    odometry_weight_entries,
    pose_logdet,
    pose_weights,
)

BAND = 5  # lower half-width of a block-tridiagonal matrix of 3x3 blocks


def _t(X: np.ndarray) -> np.ndarray:
    return X.transpose(0, 2, 1)


def _band_map() -> np.ndarray:
    """Where each entry of the band comes from, per pose k: ab[d, 3k + b] = Z[k, m[d, b]], with Z the
    diagonal block (k, k) flattened (0-8), then the block (k+1, k) below it (9-17), then a zero (18)."""
    m = np.full((BAND + 1, 3), 18)
    for d in range(BAND + 1):
        for b in range(3):
            a = b + d  # the row within the blocks from 3k on
            m[d, b] = 3 * a + b if a < 3 else (9 + 3 * (a - 3) + b if a < 6 else 18)
    return m


BAND_MAP = _band_map()


def _band(lin: Linearised, AW: np.ndarray, BW: np.ndarray) -> np.ndarray:
    """The poses' information J'WJ in LAPACK's lower band storage: ab[i - j, j] = H[i, j]."""
    n = lin.r.shape[0]
    Z = np.zeros((n, 19))
    D = _t(lin.C) @ (lin.C * lin.rw[None, :, None])
    D[:-1] += AW @ lin.A
    D[1:] += BW @ lin.B
    Z[:, :9] = D.reshape(n, 9)
    Z[:-1, 9:18] = (BW @ lin.A).reshape(n - 1, 9)  # block (k+1, k)
    return Z[:, BAND_MAP].transpose(1, 0, 2).reshape(BAND + 1, 3 * n)


@dataclass
class TrackSystem:
    """One track's normal equations: the band over its poses, their coupling to the globals, and the
    globals' own part; `factor` Cholesky-factors the band once for every solve that follows."""

    lin: Linearised
    ab: np.ndarray
    Hpg: np.ndarray  # (3n, ng)
    bp: np.ndarray  # (3n,)
    Hgg: np.ndarray  # (ng, ng)
    bg: np.ndarray  # (ng,)
    chol: np.ndarray | None = None

    @classmethod
    def build(cls, lin: Linearised, marker: bool | None) -> TrackSystem:
        """`marker`: whether the marker's columns (three; a point's two, positions only) are global
        parameters; None: the poses alone (the globals held, as the search for the noise levels needs)."""
        n = lin.r.shape[0]
        AW = _t(lin.A) @ lin.W  # matmul of stacked 3x3: einsum was ten times slower
        BW = _t(lin.B) @ lin.W
        rr = lin.r * lin.rw
        bp = (_t(lin.C) @ rr[:, :, None])[:, :, 0]
        bp[:-1] += (AW @ lin.e[:, :, None])[:, :, 0]
        bp[1:] += (BW @ lin.e[:, :, None])[:, :, 0]
        ab = _band(lin, AW, BW)
        if marker is None:
            return cls(lin, ab, np.zeros((3 * n, 0)), bp.ravel(), np.zeros((0, 0)), np.zeros(0))
        ng = 3 + lin.M.shape[2] if marker else 3
        Hpg = np.zeros((n, 3, ng))
        Hpg[:-1, :, :3] += AW @ lin.G
        Hpg[1:, :, :3] += BW @ lin.G
        GW = _t(lin.G) @ lin.W
        Hgg = np.zeros((ng, ng))
        bg = np.zeros(ng)
        Hgg[:3, :3] = np.sum(GW @ lin.G, axis=0)
        bg[:3] = np.sum((GW @ lin.e[:, :, None])[:, :, 0], axis=0)
        if marker:
            Ct = _t(lin.C)
            Mw = lin.M * lin.rw[None, :, None]
            Hpg[:, :, 3:] = Ct @ Mw
            Hgg[3:, 3:] = np.sum(_t(lin.M) @ Mw, axis=0)
            bg[3:] = np.sum((_t(lin.M) @ rr[:, :, None])[:, :, 0], axis=0)
        return cls(lin, ab, Hpg.reshape(3 * n, ng), bp.ravel(), Hgg, bg)

    def factor(self) -> np.ndarray:
        if self.chol is None:
            self.chol = cholesky_banded(self.ab, lower=True, check_finite=False)
        return self.chol

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        return cho_solve_banded((self.factor(), True), rhs, check_finite=False)

    def logdet(self) -> float:
        return 2.0 * float(np.sum(np.log(self.factor()[0])))

    def pose_step(self) -> np.ndarray:
        """The Gauss-Newton step of the poses with the globals held: (n, 3)."""
        return -self.solve(self.bp).reshape(-1, 3)

    def profiled_neg2_log_likelihood(self) -> float:
        """`neg2_log_likelihood` at the poses' optimum of this linearisation, wherever it was made: the
        cost falls by b' H^-1 b to its minimum (the search for the noise levels keeps the factors'
        geometry and changes only their weights, so each of its trials is one factorisation)."""
        step = self.solve(self.bp)
        return self.lin.cost - float(self.bp @ step) + self.lin.logdet + self.logdet()

    def neg2_log_likelihood(self) -> float:
        """-2 log of the likelihood with the poses integrated out, at a point where the poses are at
        their optimum for the globals (constants dropped): cost + log det of the factors' noise +
        log det of the poses' information (the Laplace integral, exact for the linearised model)."""
        return self.lin.cost + self.lin.logdet + self.logdet()


@dataclass
class Reduced:
    """The normal equations of all tracks reduced to the global parameters."""

    S: np.ndarray  # the globals' information, the poses profiled out
    rhs: np.ndarray
    parts: list[tuple[TrackSystem, np.ndarray, np.ndarray]]  # each track, H_pp^-1 H_pg, H_pp^-1 b_p

    def step(self) -> tuple[np.ndarray, list[np.ndarray]]:
        """The Gauss-Newton step of the globals, then of each track's poses (n, 3)."""
        d = np.sqrt(np.clip(np.diag(self.S), 1e-300, None))
        dg = -np.linalg.solve(self.S / np.outer(d, d), self.rhs / d) / d
        return dg, [-(xb + xg @ dg).reshape(-1, 3) for _, xg, xb in self.parts]


def reduce(systems: list[TrackSystem]) -> Reduced:
    ng = systems[0].Hgg.shape[0]
    S = np.zeros((ng, ng))
    rhs = np.zeros(ng)
    parts = []
    for sy in systems:
        X = sy.solve(np.column_stack([sy.Hpg, sy.bp]))
        xg, xb = X[:, :ng], X[:, ng]
        S += sy.Hgg - sy.Hpg.T @ xg
        rhs += sy.bg - sy.Hpg.T @ xb
        parts.append((sy, xg, xb))
    return Reduced(0.5 * (S + S.T), rhs, parts)


class FixedGeometry:
    """One track's factors with their geometry frozen, for the search over the noise levels.

    The odometry weight has four distinct entries per step (forward, forward x turn, turn; and
    sideways), the pose weight two (position, heading), so every product the normal equations need
    is a sum of precomputed pieces scaled by them: J'WJ = sum_m W_m J_i'J_j over the entries m = (i, j).
    The pieces are laid out with the poses last, so that a trial is a few long products and sums and
    one banded factorisation, not the 3x3 products of a fresh build (2.3 ms of numpy on a 100 s
    session; 0.5 ms this way, and the search makes hundreds)."""

    PAIRS = ((0, 0), (0, 2), (2, 2), (1, 1))  # the odometry weight's entries (forward 0, sideways 1, turn 2)

    def __init__(self, lin: Linearised, odo: Odometry) -> None:
        self.lin, self.odo = lin, odo
        A, B, C, e, r = lin.A, lin.B, lin.C, lin.e, lin.r
        n = r.shape[0]

        def sym(X: np.ndarray, Y: np.ndarray, i: int, j: int) -> np.ndarray:
            """The (i, j) entry's share of X'WY, W symmetric: x_i y_j' (+ x_j y_i' off the diagonal)."""
            out = X[:, i, :, None] * Y[:, j, None, :]
            out = out + X[:, j, :, None] * Y[:, i, None, :] if i != j else out
            return out.reshape(-1, 9)

        def vec(X: np.ndarray, i: int, j: int) -> np.ndarray:
            out = X[:, i, :] * e[:, j, None]
            return out + X[:, j, :] * e[:, i, None] if i != j else out

        def pad(X: np.ndarray, first: bool) -> np.ndarray:
            """(n-1, m) pieces of the odometry factor k on pose k (first) or k+1, as (n, m)."""
            out = np.zeros((n, X.shape[1]))
            if first:
                out[:-1] = X
            else:
                out[1:] = X
            return out

        # (9, K, n) pieces of the diagonal blocks: the pose factor's two, then the odometry factor's
        # four on the pose before it and four on the pose after it.
        diag = [sym(C, C, 0, 0) + sym(C, C, 1, 1), sym(C, C, 2, 2)]
        diag += [pad(sym(A, A, i, j), True) for i, j in self.PAIRS]
        diag += [pad(sym(B, B, i, j), False) for i, j in self.PAIRS]
        self.D = np.ascontiguousarray(np.stack(diag, axis=1).transpose(2, 1, 0))
        self.L = np.ascontiguousarray(
            np.stack([sym(B, A, i, j) for i, j in self.PAIRS], 1).transpose(2, 1, 0)
        )
        vecs = [C[:, 0, :] * r[:, 0, None] + C[:, 1, :] * r[:, 1, None], C[:, 2, :] * r[:, 2, None]]
        vecs += [pad(vec(A, i, j), True) for i, j in self.PAIRS]
        vecs += [pad(vec(B, i, j), False) for i, j in self.PAIRS]
        self.b = np.ascontiguousarray(np.stack(vecs, axis=1).transpose(2, 1, 0))  # (3, K, n)
        self.ee = np.stack([e[:, i] * e[:, j] * (1.0 if i == j else 2.0) for i, j in self.PAIRS])
        self.rr = np.array([float(np.sum(r[:, 0] ** 2 + r[:, 1] ** 2)), float(np.sum(r[:, 2] ** 2))])

    def neg2_log_likelihood(self, noise: Noise) -> float:
        """`TrackSystem.profiled_neg2_log_likelihood` of the factors reweighted to `noise`."""
        w, logdet_odo = odometry_weight_entries(self.odo, noise)  # (4, n-1)
        rw = pose_weights(noise, self.lin.heading)
        n = self.lin.r.shape[0]
        K = np.zeros((10, n))
        K[0], K[1] = rw[0], rw[2]
        K[2:6, :-1] = w
        K[6:10, 1:] = w
        D = np.einsum("ikn,kn->ni", self.D, K)
        L = np.einsum("ikn,kn->ni", self.L, w)
        bp = np.einsum("ikn,kn->ni", self.b, K)
        cost = float(rw[0] * self.rr[0] + rw[2] * self.rr[1] + np.sum(w * self.ee))
        Z = np.zeros((n, 19))
        Z[:, :9] = D
        Z[:-1, 9:18] = L
        ab = Z[:, BAND_MAP].transpose(1, 0, 2).reshape(BAND + 1, 3 * n)
        chol = cholesky_banded(ab, lower=True, check_finite=False)
        half = blas.dtbsv(BAND, chol, bp.ravel(), lower=1)  # L^-1 b, so that b' H^-1 b = |L^-1 b|^2
        logdet_h = 2.0 * float(np.sum(np.log(chol[0])))
        return cost - float(half @ half) + logdet_odo + pose_logdet(n, noise, self.lin.heading) + logdet_h
