"""Antonelli & Chiaverini 2007, Sect. 3.3: wheel velocities instead of encoder positions.

Some robots report wheel speeds rather than positions (the Khepera's `E`
command reads them, in pulses per 10 ms). Integrated over time they become
wheel angles, and the rest is `paper`. A session carries them as columns
`speed_left` and `speed_right` of encoders.csv, in encoder ticks per second;
the trapezoid rule integrates them, and an encoder gap is not integrated
across (the track builder splits there, as it does for counts).

Integrated speeds drift where counts do not: speed noise becomes a random walk
in wheel angle, so this method is for robots that cannot report positions.
"""

from __future__ import annotations

from labtool.estimation.methods import paper
from labtool.estimation.result import Estimate
from labtool.estimation.tracks import TrackSet


def estimate(trackset: TrackSet) -> Estimate:
    """`paper` on tracks whose wheel angles were integrated from speeds (`preparation.wheels`)."""
    if trackset.source != "speeds":
        raise ValueError("the velocity method needs tracks built from wheel speeds")
    result = paper.estimate(trackset, method="velocity")
    result.diagnostics["integration"] = "trapezoid rule over the encoder readings' speed columns"
    return result
