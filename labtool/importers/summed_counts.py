"""A side of several wheels as one integer count: their counts summed, at k wheels' resolution.

A skid-steer's side is the mean of its wheels, but a mean of counts is not a whole count. Summed
and scaled to k = lcm(left wheels, right wheels), both sides are integers of one resolution,
ticks_per_rev * k counts per revolution, and each sum is k times the side's mean exactly: no
second rounding (`labtool.session.wheel_noise.summed_rounding` says what the wheels' own
roundings add). The ROS bag and the CSV importers store several wheels a side this way.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def summed_counts(wheels: Sequence[np.ndarray] | np.ndarray, k: int) -> np.ndarray:
    """The side's count at each reading: the sum of its wheels' whole counts (one array a wheel),
    scaled by k / (its wheels), as int64."""
    return np.sum(wheels, axis=0).astype(np.int64) * (k // len(wheels))
