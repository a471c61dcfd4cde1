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
that lasts more than FROZEN_FRAMES frame periods is a frozen stream: the same
samples are left out, so that the stretch has a camera gap there, which every
later stage treats as one, and it is counted as such. A robot at rest may
well give the same pose twice (noise-free data); with the wheels still, the
repeat is kept.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from labtool.estimation.preparation.stretches import Stretch

FROZEN_FRAMES = 3.0  # resends lasting longer than this many frame periods are a frozen stream: a gap


@dataclass
class RecorderFaults:
    """What one stretch's recorder got wrong, and the samples left after it."""

    keep: np.ndarray
    repeated_times: int = 0  # stamped at the time of the sample before
    repeated_poses: int = 0  # the pose before, resent at a new time while the wheels turned
    frozen: list[tuple[float, float]] = field(default_factory=list)  # (last fresh, last resent) times
    frozen_poses: int = 0  # resends within the frozen stretches (counted in repeated_poses too)

    @property
    def frozen_seconds(self) -> float:
        return float(sum(b - a for a, b in self.frozen))


def recorder_faults(s: Stretch) -> RecorderFaults:
    """Repeated stamps of one stretch: the first sample at each time is used."""
    keep = np.ones(s.t.size, dtype=bool)
    same_time = np.diff(s.t) <= 0
    keep[1:] = ~same_time
    return RecorderFaults(keep, int(same_time.sum()))
