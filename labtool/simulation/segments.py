"""Segment sessions, the kinds `labtool simulate` does not make: for the estimator tests and benchmarks.

`labtool simulate` drives one identification path and one validation path
continuously. The estimators also read sessions made of many phases with
rests in between: endpoint sessions (poses only at rest, paper Sect. 3.2),
UMBmark squares driven clockwise and counter-clockwise, sessions with wheel
speeds instead of counts (Sect. 3.3), a camera whose clock lags, a marker
off the wheel axle. These are lists of `Segment`s run through the one
simulator (`simulation.core.simulate_segments`, the lab described by
`LabConfig`), so the estimators read them exactly as they read real folders.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from labtool.kinematics.profiles import load_profile
from labtool.planning.paths import SpeedSchedule, make_path
from labtool.simulation.core import LabConfig, Segment, simulate_segments


def spin(duration: float, units: float = 4.0, direction: float = 1.0) -> SpeedSchedule:
    """Turning on the spot at `units` robot speed units per wheel."""
    return SpeedSchedule(
        "spin",
        np.array([0.0]),
        np.array([-direction * units]),
        np.array([direction * units]),
        duration,
        hold=True,
        description={"kind": "spin"},
    )


def straight(duration: float, units: float = 10.0) -> SpeedSchedule:
    return SpeedSchedule(
        "straight",
        np.array([0.0]),
        np.array([units]),
        np.array([units]),
        duration,
        hold=True,
        description={"kind": "straight"},
    )


def arc(duration: float, left: float, right: float) -> SpeedSchedule:
    return SpeedSchedule(
        "arc",
        np.array([0.0]),
        np.array([left]),
        np.array([right]),
        duration,
        hold=True,
        description={"kind": "arc", "left": left, "right": right},
    )


# --------------------------------------------------------------------------- ready-made sessions


def endpoint_session(
    out: Path | str, config: LabConfig | None = None, *, motions: int = 8, rest: float = 1.5
) -> Path:
    """Arcs of varied curvature both ways and straight runs, poses only at rest (paper Sect. 3.2)."""
    config = config or LabConfig()
    rng = np.random.default_rng(config.seed + 7)
    segs: list[Segment] = [Segment(None, rest)]
    for i in range(motions):
        base = rng.uniform(6.0, 12.0)
        turn = rng.uniform(0.2, 0.9) * base * (1 if i % 2 == 0 else -1)
        if i % 4 == 3:
            turn = 0.0
        duration = float(rng.uniform(3.0, 6.0))
        segs.append(Segment("trajectory", duration, arc(duration, base - turn, base + turn), poses=False))
        segs.append(Segment(None, rest))
    return simulate_segments(out, segs, config)


def umbmark_session(
    out: Path | str,
    config: LabConfig | None = None,
    *,
    runs: int = 3,
    side: float = 0.4,
    rest: float = 1.5,
) -> Path:
    """UMBmark: `runs` closed squares clockwise and as many counter-clockwise, resting in between."""
    config = config or LabConfig()
    profile = load_profile(config.profile)
    segs: list[Segment] = [Segment(None, rest)]
    for direction in ("cw", "ccw"):
        for i in range(runs):
            # A duration shorter than a lap gives one whole lap (make_path rounds to whole laps).
            sched = make_path("square", 1.0, profile, side=side, direction=direction)
            segs.append(Segment(f"umbmark-{direction}-{i + 1}", sched.duration, sched))
            segs.append(Segment(None, rest))
    return simulate_segments(out, segs, config)
