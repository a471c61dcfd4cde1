"""The onboard procedure's path (docs/onboard.md): a tape-measured straight run between two rests, then the
chosen path, for a session observed by the robot's own gyro instead of a camera.

The gyro gives the heading and no length: the run gives the one length, measured between marks
of the axle midpoint where the robot stood still before and after it. The rests also show the
gyro's bias alone. Everything is one identification (the rests, the run and the path are one
stretch for the gyro), so the phases are all named `identification`.
"""

from __future__ import annotations

from labtool.kinematics.profiles import RobotProfile
from labtool.planning.taped import measured_run, rest
from labtool.session.distances import MARK  # s into a rest (or before its end): the run's stamps
from labtool.simulation.core import Segment

REST = 2.0  # s still before and after the measured run: the tape's marks, and the gyro's bias alone


def onboard_segments(
    path: list[Segment], profile: RobotProfile, metres: float, speed: float
) -> tuple[list[Segment], tuple[tuple[float, float], ...]]:
    """Rest, the measured run, rest, then `path`; and the run's (t0, t1) in session seconds."""
    run = measured_run(profile, metres, speed)
    head = [
        Segment("identification", REST, rest(REST)),
        Segment("identification", run.duration, run),
        Segment("identification", REST, rest(REST)),
    ]
    t0 = REST - MARK
    t1 = round(2 * REST + run.duration - MARK, 6)
    return head + path, ((t0, t1),)
