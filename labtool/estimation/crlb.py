"""The Cramér-Rao bound of a session's own trajectory and noise: the yardstick beside every estimate.

For white pose noise (sigma_xy, sigma_theta) and exact encoders, the Fisher
information of (r_right, r_left, wheelbase, initial pose of each track) is
J^T W J, with J the Jacobian of the dead-reckoned poses at the camera times.
Tracks without a heading (theta NaN: positions only) give the bound of the
positions-only model: x and y rows only, sigma_theta unused, each track's start
heading still a nuisance (`trajectory.TrajectoryModel`).
Its inverse bounds the covariance of any unbiased estimator, so std / CRLB
says how much of the data's information a method leaves unused. The
normalised 3x3 information (the nuisance poses profiled out) also gives the
condition number of the full problem.

It is the bound of the model ml fits: a track longer than 180 s in ml's ROUNDING_WINDOW windows, each
with its own start pose (on an hour 18 % wider than the whole tracks' bound, which no fit of the
windows reaches), so that the bound beside paper or rls alone, ml's own and `labtool plan`'s
prediction are one; the windows' blocks are summed one at a time (`TrajectoryModel.each_block`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from labtool.estimation.methods.ml.options import ROUNDING_WINDOW
from labtool.estimation.tracks import Track, windows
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
    model = TrajectoryModel(windows(tracks, ROUNDING_WINDOW), offset=False, marker=marker is not None)
    m = marker or NO_MARKER
    z = model.pack(params, model.initial_poses(params, 0.0, m), 0.0, m)
    profiled = normal_equations(model.each_block(z, (sigma_xy, sigma_theta))).S
    return Bound.from_cov(np.linalg.pinv(profiled)[:3, :3])


@dataclass
class MarkerBound:
    """The bound of the model that estimates the marker's pose on the robot too, and the marker's own.

    `bound` is that of (r_right, r_left, wheelbase) with the marker's three unknowns (forward, left,
    yaw: `TrajectoryModel(marker=True)`) profiled out, as ml fits them; `marker_std` the marker's
    (m, m, rad), infinite where the information does not fix them at all. Positions without a heading
    make the marker a point: two unknowns, and its yaw's std NaN.
    """

    bound: Bound
    marker_std: np.ndarray


def cramer_rao_with_marker(
    tracks: list[Track],
    params: Params,
    sigma_xy: float,
    sigma_theta: float,
    *,
    marker: Marker = NO_MARKER,
) -> MarkerBound:
    """`cramer_rao` with the marker estimated, and the marker's own bound from the same information
    (what `labtool plan` predicts, to say whether ml would fit the marker:
    `identifiability.marker_identified`)."""
    model = TrajectoryModel(windows(tracks, ROUNDING_WINDOW), offset=False, marker=True)
    z = model.pack(params, model.initial_poses(params, 0.0, marker), 0.0, marker)
    profiled = normal_equations(model.each_block(z, (sigma_xy, sigma_theta))).S
    cov = np.linalg.pinv(profiled)
    marker_var = np.diag(cov)[model.marker_slice]
    # A direction the information does not see has no bound: the pseudo-inverse's 0 is not one.
    seen = np.linalg.matrix_rank(profiled) == profiled.shape[0]
    std = np.sqrt(np.clip(marker_var, 0.0, None)) if seen else np.full(marker_var.size, np.inf)
    if std.size == 2:  # positions without a heading: the marker is a point, whose yaw is nothing (NaN)
        std = np.append(std, np.nan)
    return MarkerBound(Bound.from_cov(cov[:3, :3]), std)
