"""Wheel speeds integrated to wheel angles on their own stamps, and what the integration adds.

Some drivers publish no wheel positions, only speeds: a `JointState` with velocities, or a
motor controller's rpm per wheel (AgileX Scout bases, many CAN motor drivers). A session holds
wheel angles, so the speeds are integrated by the trapezoid rule on the stamps they carry:
angle_k = angle_(k-1) + (w_(k-1) + w_k) / 2 * (t_k - t_(k-1)); or, for speeds that are the mean
over the step before their stamp (`--speed-mean-before`), by the rectangle rule that is exact for
them, angle_k = angle_(k-1) + w_k * (t_k - t_(k-1)).

The rule is exact for a speed that changes linearly within a step. A speed that is the mean over
the period before its stamp (a controller that differences its counts) or that changes at an
unknown moment of the step leaves each step's increment uncertain by up to half the speed's
change times the step, |w_k - w_(k-1)| dt / 2, taken as uniform (variance e^2 / 3). A speed
published with a resolution q (integer rpm) adds q dt, uniform (variance (q dt)^2 / 12). Unlike
an encoder's rounding, which each reading has afresh, these errors add up from step to step:
the angle's error is a random walk. The manifest records its variance per second
(`source.wheels.integration.walk_variance_rad2_per_s`), not per step: wheels published at
different rates are resampled onto one wheel's stamps, and only a rate means the same there
(a wheel at 100 Hz adds five of its steps to each row of a 20 Hz one).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# Speed units and their factor to rad/s.
SPEED_UNITS: dict[str, float] = {
    "rad/s": 1.0,
    "rpm": 2.0 * math.pi / 60.0,
    "rev/s": 2.0 * math.pi,
    "deg/s": math.pi / 180.0,
}


@dataclass(frozen=True)
class Integrated:
    """Wheel angles (rad) at the speeds' stamps, and the integration's error per step."""

    angle: np.ndarray
    variance_per_s: float  # rad^2/s: the variance the steps add to the angle per second (a random walk)
    resolution: float  # rad/s: the smallest change the speed stream shows (0 if it never changes)


def resolution(w: np.ndarray) -> float:
    """The speed stream's quantum: the smallest nonzero change between two of its values."""
    steps = np.abs(np.diff(np.unique(w)))
    steps = steps[steps > 0]
    return float(steps.min()) if steps.size else 0.0


def integrate_speeds(t: np.ndarray, w: np.ndarray, mean_before: bool = False) -> Integrated:
    """The integral of speeds `w` (rad/s) at increasing times `t` (s), from angle 0.

    Trapezoid rule for speeds at their stamps; with `mean_before`, each speed is the mean over the
    step before its stamp (a controller that differences its counts over its period), and the
    rectangle rule w_k (t_k - t_(k-1)) is exact for it -- the trapezoid would lag it by half a step,
    which an estimator sees as a clock offset.
    """
    dt = np.diff(t)
    inc = w[1:] * dt if mean_before else 0.5 * (w[1:] + w[:-1]) * dt
    angle = np.concatenate(([0.0], np.cumsum(inc)))
    if not dt.size:
        return Integrated(angle, 0.0, 0.0)
    q = resolution(w)
    # A mean over the step leaves only its own resolution; a speed at the stamp, the moment of change.
    half_change = 0.0 if mean_before else 0.5 * np.diff(w) * dt
    per_step = half_change**2 / 3.0 + (q * dt) ** 2 / 12.0
    return Integrated(angle, float(np.sum(per_step) / (t[-1] - t[0])), q)  # t increases: a span > 0
