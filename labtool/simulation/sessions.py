"""Whole simulated sessions, as `labtool simulate` writes them: the operator's path choice, driven in seconds.

`labtool simulate` exists so that the estimators, the validation and the file
format can be exercised in seconds on data whose truth is known. A whole
session is the plan `labtool run` would drive -- identification on the chosen
path, validation on another (`labtool.planning.choice.PathPlan`, the same
options and defaults) -- run through the one simulator (`simulation.core`).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path

from labtool.errors import BadInput
from labtool.kinematics.profiles import load_profile
from labtool.planning.choice import PathPlan
from labtool.planning.paths import PATH_KINDS, SpeedSchedule
from labtool.session.distances import RUN_STDS
from labtool.simulation.core import DEFAULT_TRUE, LabConfig, Segment, simulate_segments
from labtool.simulation.onboard import onboard_segments

__all__ = ["DEFAULT_TRUE", "SimulationConfig", "simulate_session"]


@dataclass
class SimulationConfig(LabConfig, PathPlan):
    """A path plan driven in the simulated lab; one `seed` shapes the generic path and the noise.

    The path fields (kind, duration, validation_kind, validation, speed,
    radius, side, bound, direction) are `PathPlan`'s, with its defaults; the
    lab's (truth, noise, sampling) are `LabConfig`'s. `follow` has no effect:
    the simulated robot drives the schedule as planned. With `reference` "imu" the session
    begins with a straight run of `run_length` metres between two rests, measured with the tape
    (labtool.simulation.onboard).
    """

    run_length: float = 1.0

    @classmethod
    def from_plan(cls, plan: PathPlan, **lab: object) -> SimulationConfig:
        """The plan of `labtool simulate`'s path options, in a lab described by `LabConfig` fields."""
        return cls(**{f.name: getattr(plan, f.name) for f in fields(PathPlan)}, **lab)  # type: ignore[arg-type]

    def check(self) -> None:
        LabConfig.check(self)
        PathPlan.check(self)
        for kind in (self.kind, self.validation_path if self.validation > 0 else self.kind):
            if kind not in PATH_KINDS:  # the operator's hand-driven path needs an operator
                raise BadInput(f"a simulated session drives one of {', '.join(PATH_KINDS)}, not '{kind}'")
        if self.reference == "imu" and not self.run_length >= RUN_STDS * self.tape_std:
            # The reader refuses a run shorter than that (and the tape's noise could make it negative).
            raise BadInput(
                f"--run-length {self.run_length:g} m is shorter than {RUN_STDS:g} times --tape-std "
                f"({self.tape_std:g} m): make the run at least {RUN_STDS * self.tape_std:g} m or the tape's "
                "std smaller"
            )


def simulate_session(out: Path | str, config: SimulationConfig | None = None) -> Path:
    """Write a complete simulated session to the folder `out` and return it."""
    config = config or SimulationConfig()
    config.check()
    segments = []
    for phase in config.plans(load_profile(config.profile)):
        schedule = phase.schedule
        assert isinstance(schedule, SpeedSchedule)  # check() refused the operator's hand-driven path
        # Closed-loop paths last a whole number of laps, so a phase lasts as long as its schedule.
        segments.append(Segment(phase.name, schedule.duration, schedule))
    if config.reference == "imu":
        segments, config.measured = onboard_segments(
            segments, load_profile(config.profile), config.run_length, config.speed
        )
    return simulate_segments(out, segments, config, component="simulate")
