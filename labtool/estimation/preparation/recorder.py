"""The recorder's faults, found first in the pose stage: stamps repeated, poses resent, a stream frozen.

Real recorders do not send one fresh pose per stamp. A tracker with a coarse
clock stamps two frames alike; a publisher that runs faster than its source
resends the last pose at a new stamp (identical x, y, theta); a motion-capture
system that has lost the rigid body keeps sending its last pose for seconds.
None of these is a measurement: a repeated stamp adds no increment and a zero
time step breaks the fits, a resent pose says the robot stood still while the
encoders say it drove (46 % of a real skid-steer recording's rows), and a
frozen stretch is a camera gap dressed as data.

Each sample is judged against the one before it in the stretch (rows are in
time order): at the same time, it is left out (the first at each time is
used); with the same pose while the wheels turned in between, it is a resend
and left out, the first of its run kept at its own stamp. A run of resends
that lasts more than FROZEN_FRAMES frame periods is a frozen stream, a gap and
not data: the stretch is cut there (`stretches.split_run`), as at an encoder
gap, so that no increment, no unwrapping and no dead reckoning spans it, and
each side is a track of its own. A robot at rest may
well give the same pose twice (noise-free data); with the wheels still, the
repeat is kept.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from labtool.estimation.preparation.stretches import Stretch
from labtool.estimation.stats import median

FROZEN_FRAMES = 3.0  # resends lasting longer than this many frame periods are a frozen stream: a gap


@dataclass
class RecorderFaults:
    """What one stretch's recorder got wrong, and the samples left after it."""

    keep: np.ndarray
    repeated_times: int = 0  # stamped at the time of the sample before
    repeated_poses: int = 0  # the pose before, resent at a new time while the wheels turned
    # Per frozen stretch: the time of its last fresh sample and of the next fresh one (inf: none came).
    frozen: list[tuple[float, float]] = field(default_factory=list)
    frozen_poses: int = 0  # resends within the frozen stretches (counted in repeated_poses too)
    frozen_seconds: float = 0.0  # from the last fresh sample to the last resend, summed


def recorder_faults(s: Stretch) -> RecorderFaults:
    """Repeated stamps, resent poses and frozen stretches of one stretch (see the module notes)."""
    n = s.t.size
    keep = np.ones(n, dtype=bool)
    if n < 2:
        return RecorderFaults(keep)
    keep[1:] = np.diff(s.t) > 0  # the first sample at each time
    rows = np.flatnonzero(keep)
    x, y, th, pr, pl = (v[rows] for v in (s.x, s.y, s.theta, s.phi_r, s.phi_l))
    same_pose = (np.diff(x) == 0) & (np.diff(y) == 0) & (np.diff(th) == 0)
    moved = (np.diff(pr) != 0) | (np.diff(pl) != 0)
    resent = np.concatenate(([False], same_pose & moved))
    keep[rows[resent]] = False
    out = RecorderFaults(keep, n - rows.size, int(resent.sum()))
    if not resent.any():
        return out
    # The frame period of the fresh samples; a stream frozen from its second sample on has one fresh
    # sample only, and its stamps' own period stands in (a stream frozen to its end is frozen too).
    fresh_t = s.t[keep] if keep.sum() >= 2 else s.t[rows]
    frame = float(median(np.diff(fresh_t)))
    # Runs of resends: rows a..b-1 (b exclusive) of `rows`, the fresh one before them at a - 1.
    edges = np.diff(np.concatenate(([0], resent.astype(np.int8), [0])))
    for a, b in zip(np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist(), strict=True):
        fresh, last = float(s.t[rows[a - 1]]), float(s.t[rows[b - 1]])
        if last - fresh > FROZEN_FRAMES * frame:
            out.frozen.append((fresh, float(s.t[rows[b]]) if b < rows.size else math.inf))
            out.frozen_poses += b - a
            out.frozen_seconds += last - fresh
    return out
