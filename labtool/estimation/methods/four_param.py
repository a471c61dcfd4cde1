"""The 4-parameter model of Antonelli, Chiaverini & Fusco (IEEE T-RO 21(5), 2005).

[v, w] = C [wR, wL] with the four entries of C free. The physical model ties
them (c11 = rR/2, c12 = rL/2, c21 = rR/b, c22 = -rL/b), which forces
c11 c22 + c12 c21 = 0; fitted freely, that *consistency residual* measures
how far the data are from the physical model -- a marker off the wheel axle,
slip that differs in turns and on straights, a camera whose scale differs
along its axes. Each row of C implies physical parameters of its own
(`Params.from_c_rows`); when the model holds they agree.

Fitted linearly with the same increments as `paper`: row 2 from heading
increments (that is step 1), row 1 from the projected displacements on the
wheel increments themselves rather than on their constrained combination.
Because it also needs no sign assumption, its signs are what the wheel and
encoder checks read.
"""

from __future__ import annotations

import numpy as np

from labtool.estimation.methods import paper
from labtool.estimation.result import FourParamEstimate
from labtool.estimation.stats import fit_increments
from labtool.estimation.tracks import TrackSet


def estimate(trackset: TrackSet) -> FourParamEstimate:
    lag = trackset.instrument_lag
    row2, proj = paper.shared(trackset, lag)
    # Path-length increment ds = c11 dphi_R + c12 dphi_L, seen as the projected chord ds sinc(dtheta/2).
    X = [np.column_stack([p.sr, p.sl]) for p in proj]
    row1 = fit_increments(X, [p.y for p in proj], [p.U for p in proj], lag=lag)
    c = np.array([[row1.coef[0], row1.coef[1]], [row2.coef[0], row2.coef[1]]])
    cov = np.zeros((4, 4))
    cov[:2, :2] = row1.cov
    cov[2:, 2:] = row2.cov
    diagnostics = {
        "sigma_theta": row2.sigma,
        "sigma_xy": row1.sigma,
        "n_increments": trackset.n_increments,
        "instrument_lag": lag,
    }
    return FourParamEstimate(c, cov, diagnostics)
