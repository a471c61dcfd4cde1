"""The Cramér-Rao bound of a session's own trajectory and noise: the yardstick beside every estimate.

For white pose noise (sigma_xy, sigma_theta) and exact encoders, the Fisher
information of (r_right, r_left, wheelbase, initial pose of each track) is
J^T W J, with J the Jacobian of the dead-reckoned poses at the camera times.
Its inverse bounds the covariance of any unbiased estimator, so std / CRLB
says how much of the data's information a method leaves unused. The
normalised 3x3 information (the nuisance poses profiled out) also gives the
condition number of the full problem.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from labtool.estimation.tracks import Track
from labtool.estimation.trajectory import NO_MARKER, Marker, TrajectoryModel, normal_equations
from labtool.kinematics.params import Params


@dataclass
class Bound:
    cov: np.ndarray  # 3x3 lower bound on the covariance of (r_right, r_left, wheelbase)
    condition: float  # condition number of the normalised (profiled) information of the 3 parameters

    @property
    def std(self) -> np.ndarray:
        return np.sqrt(np.clip(np.diag(self.cov), 0.0, None))

    @classmethod
    def from_cov(cls, cov: np.ndarray) -> Bound:
        profiled = np.linalg.pinv(cov)
        d = 1.0 / np.sqrt(np.clip(np.diag(profiled), 1e-300, None))
        return cls(0.5 * (cov + cov.T), float(np.linalg.cond(profiled * np.outer(d, d))))


def cramer_rao(
    tracks: list[Track],
    params: Params,
    sigma_xy: float,
    sigma_theta: float,
    *,
    marker: Marker | None = None,
) -> Bound:
    """The bound on (r_right, r_left, wheelbase); with `marker` (the camera's point off the axle, as
    ml fits it), the bound of the model that estimates the marker's pose too: wider, by what the
    marker's three unknowns take from the data."""
    model = TrajectoryModel(tracks, offset=False, marker=marker is not None)
    m = marker or NO_MARKER
    z = model.pack(params, model.initial_poses(params, 0.0, m), 0.0, m)
    profiled = normal_equations(model.blocks(z, (sigma_xy, sigma_theta))).S
    return Bound.from_cov(np.linalg.pinv(profiled)[:3, :3])
