"""Dead reckoning from encoder counts with the exact arc update.

Between two encoder samples the wheels are assumed to turn at constant speed,
so the robot moves on a circular arc: the chord has length ds*sin(h)/h with
h = dtheta/2, at heading theta + h. Unlike the Euler update this is exact for
piecewise-constant wheel speeds and does not depend on the sampling rate,
which is what lets estimation and validation compare odometry with the camera
at the 1e-4 level. Wheel arguments are keyword-only: sessions store (left,
right) but the paper writes (right, left), and a silent swap is a classic bug.
Everything is vectorised (cumulative sums), so an hour of
data dead-reckons in milliseconds.
"""

from __future__ import annotations

import math

import numpy as np

from labtool.kinematics.params import Params


def wheel_angles(counts: np.ndarray, ticks_per_rev: float) -> np.ndarray:
    """Continuous encoder counts -> wheel angles in radians (DESIGN: theta = counts*2pi/ticks)."""
    return np.asarray(counts, dtype=float) * (2.0 * math.pi / ticks_per_rev)


def increments(
    *, theta_right: np.ndarray, theta_left: np.ndarray, params: Params
) -> tuple[np.ndarray, np.ndarray]:
    """Per-interval path length ds and heading change dtheta (paper eq. 3 integrated)."""
    d_r = np.diff(np.asarray(theta_right, dtype=float))
    d_l = np.diff(np.asarray(theta_left, dtype=float))
    ds = 0.5 * (params.r_right * d_r + params.r_left * d_l)
    dtheta = params.alpha_right * d_r + params.alpha_left * d_l
    return ds, dtheta


def integrate(
    ds: np.ndarray, dtheta: np.ndarray, pose0: tuple[float, float, float] = (0.0, 0.0, 0.0)
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Poses after each increment, the first element being pose0 (len = len(ds) + 1)."""
    x0, y0, th0 = (float(v) for v in pose0)
    ds = np.asarray(ds, dtype=float)
    dtheta = np.asarray(dtheta, dtype=float)
    theta = th0 + np.concatenate(([0.0], np.cumsum(dtheta)))
    half = 0.5 * dtheta
    chord = ds * np.sinc(half / np.pi)  # np.sinc(x) = sin(pi x)/(pi x)
    heading = theta[:-1] + half
    x = x0 + np.concatenate(([0.0], np.cumsum(chord * np.cos(heading))))
    y = y0 + np.concatenate(([0.0], np.cumsum(chord * np.sin(heading))))
    return x, y, theta


def dead_reckon(
    *,
    theta_right: np.ndarray,
    theta_left: np.ndarray,
    params: Params,
    pose0: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Poses (x, y, unwrapped theta) at every wheel-angle sample, starting from pose0 at the first."""
    ds, dtheta = increments(theta_right=theta_right, theta_left=theta_left, params=params)
    return integrate(ds, dtheta, pose0)


def dead_reckon_counts(
    *,
    right: np.ndarray,
    left: np.ndarray,
    params: Params,
    ticks_per_rev: float,
    pose0: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`dead_reckon` on raw continuous counts."""
    return dead_reckon(
        theta_right=wheel_angles(right, ticks_per_rev),
        theta_left=wheel_angles(left, ticks_per_rev),
        params=params,
        pose0=pose0,
    )


def path_length(ds: np.ndarray) -> float:
    """Distance travelled by the axle midpoint, whatever the direction of travel."""
    return float(np.sum(np.abs(ds)))
