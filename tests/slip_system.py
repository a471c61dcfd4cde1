"""The slip model's normal equations written out densely, to check the banded solver's against.

Shared by tests/test_estimation_slip.py (poses with headings) and tests/test_estimation_slip_positions.py
(positions only: the heading rows weighted nought, the marker a point of two columns)."""

from __future__ import annotations

import numpy as np


def dense_normal(lin, marker: bool) -> tuple[np.ndarray, np.ndarray]:
    """J'WJ and J'W r of one track written out densely from the factors' Jacobians (`linearise`)."""
    n = lin.r.shape[0]
    ng = 3 + (lin.M.shape[2] if marker else 0)
    H = np.zeros((3 * n + ng, 3 * n + ng))
    b = np.zeros(3 * n + ng)
    for k in range(n - 1):
        J = np.zeros((3, 3 * n + ng))
        J[:, 3 * k : 3 * k + 3] = lin.A[k]
        J[:, 3 * k + 3 : 3 * k + 6] = lin.B[k]
        J[:, 3 * n : 3 * n + 3] = lin.G[k]
        H += J.T @ lin.W[k] @ J
        b += J.T @ lin.W[k] @ lin.e[k]
    for k in range(n):
        J = np.zeros((3, 3 * n + ng))
        J[:, 3 * k : 3 * k + 3] = lin.C[k]
        if marker:
            J[:, 3 * n + 3 :] = lin.M[k]
        H += J.T @ np.diag(lin.rw) @ J
        b += J.T @ np.diag(lin.rw) @ lin.r[k]
    return H, b


def assert_banded_is_dense(sy, H: np.ndarray, b: np.ndarray) -> None:
    """The banded system `sy` (`TrackSystem`) entry by entry against the dense (H, b) of its track."""
    n3 = sy.bp.size
    band = np.zeros((n3, n3))
    for diag in range(sy.ab.shape[0]):
        idx = np.arange(n3 - diag)
        band[idx + diag, idx] = sy.ab[diag, : n3 - diag]
    assert np.allclose(np.tril(H[:n3, :n3]), band, rtol=1e-10, atol=1e-6)
    assert np.allclose(H[:n3, n3:], sy.Hpg, rtol=1e-10, atol=1e-6)
    assert np.allclose(H[n3:, n3:], sy.Hgg, rtol=1e-10, atol=1e-3)
    assert np.allclose(b, np.concatenate([sy.bp, sy.bg]), rtol=1e-10, atol=1e-6)
