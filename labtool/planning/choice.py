"""The plan of an experiment: which phases, on which paths, from the operator's few choices.

Shared by `labtool run`, `labtool plan`, `labtool simulate` and the app, so
that the same words give the same session everywhere: identification on the
chosen path, then validation on a *different* path (validating on the path
the estimate was fitted on would flatter it). The choice is described once,
here: its fields and defaults (`PathPlan`), the numbers' labels, units and
least values (`PATH_NUMBERS`) and the directions in words (`DIRECTION_WORDS`), from which
the commands declare their options (labtool/commands/path_options.py) and
the app builds its Path form (labtool/tui/screens/path.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from labtool.errors import BadInput
from labtool.planning.paths import MAX_PHASE

if TYPE_CHECKING:  # the plan is light data; numpy and the paths come in when phases are built
    from labtool.kinematics.profiles import RobotProfile
    from labtool.planning.paths import OperatorDrive, SpeedSchedule


@dataclass
class PhasePlan:
    """One phase: a name from the session format, a schedule, and whether to follow it with the camera."""

    name: str
    schedule: SpeedSchedule | OperatorDrive
    follow: bool = False


OPERATOR = "operator"  # the operator drives with the arrow keys (the TUI), not a schedule


def default_validation_kind(kind: str) -> str:
    return "figure8" if kind == "generic" else "generic"


@dataclass(frozen=True)
class PathNumber:
    """One number of the choice: `--NAME` on the command line, `LABEL UNIT` in the app's form."""

    name: str  # the PathPlan field
    label: str
    unit: str
    minimum: float  # the least value either front end accepts
    maximum: float  # the greatest: past it a schedule would not fit in memory, or no robot drives it
    help: str

    def describe(self, default: float) -> str:
        return f"{self.help}, {self.unit} (default {default:g})"


PATH_NUMBERS = (
    PathNumber("duration", "duration", "s", 1.0, MAX_PHASE, "identification time"),
    PathNumber("validation", "validation", "s", 0.0, MAX_PHASE, "validation time, on another path (0: none)"),
    PathNumber("speed", "speed", "m/s", 0.005, 2.0, "body speed"),
    PathNumber("radius", "radius", "m", 0.02, 10.0, "turn radius of circle and figure8"),
    PathNumber("side", "side", "m", 0.02, 10.0, "square side and spin-and-line line length"),
    PathNumber("bound", "bound", "m", 0.05, 10.0, "radius around the start the generic path stays within"),
)
# The app's straight runs for a tape after the other phases (labtool/planning/taped.py): paced by the
# operator's keys, so the app's alone; a recording's runs are added afterwards by `session add-distance`.
MAX_TAPED_RUNS = 10
TAPED_LENGTH = PathNumber(
    "taped_length", "taped run", "m", 0.05, 20.0, "length of each straight run measured with a tape"
)
# The ways round a closed path goes (labtool.planning.paths.SQUARE_DIRECTIONS), in words.
DIRECTION_WORDS = {"ccw": "counter-clockwise", "cw": "clockwise", "both": "both ways (square only)"}


@dataclass
class PathPlan:
    """The operator's choice of paths, as the commands' path options or the app's Path form give it.

    Its defaults are every front end's defaults.
    """

    kind: str = "generic"
    duration: float = 100.0
    validation_kind: str | None = None  # None: the default other kind
    validation: float = 60.0
    speed: float = 0.08
    radius: float = 0.15
    side: float = 0.4
    bound: float = 0.45
    direction: str = "ccw"
    seed: int = 0
    follow: bool = True
    taped_runs: int = 0  # straight runs after the others, for the tape (the app's Run step paces them)
    taped_length: float = 0.5

    def check(self) -> None:
        """Refuse numbers, kinds and directions no front end accepts, with what to change.

        Whether a path fits the arena and the robot is `planning.paths.check_path`'s to say.
        """
        from labtool.planning.paths import PATH_KINDS, SQUARE_DIRECTIONS

        for number in PATH_NUMBERS:
            value = getattr(self, number.name)
            if not isinstance(value, int | float) or math.isnan(value) or value < number.minimum:
                raise BadInput(f"the {number.label} must be at least {number.minimum:g} {number.unit}")
            if value > number.maximum:
                raise BadInput(f"the {number.label} must be at most {number.maximum:g} {number.unit}")
        for kind in (self.kind, self.validation_path):
            if kind not in (*PATH_KINDS, OPERATOR):
                raise BadInput(f"unknown path '{kind}'; choose one of {', '.join(PATH_KINDS)}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or not 0 <= self.seed < 2**63:
            raise BadInput(f"the seed is a whole number from 0 (not {self.seed})")
        if self.direction not in SQUARE_DIRECTIONS:
            raise BadInput(f"the direction is one of {', '.join(SQUARE_DIRECTIONS)}, not '{self.direction}'")
        runs = self.taped_runs
        if isinstance(runs, bool) or not isinstance(runs, int) or not 0 <= runs <= MAX_TAPED_RUNS:
            raise BadInput(f"the taped runs are a whole number from 0 to {MAX_TAPED_RUNS} (not {runs})")
        length = self.taped_length
        if not isinstance(length, int | float) or not TAPED_LENGTH.minimum <= length <= TAPED_LENGTH.maximum:
            raise BadInput(
                f"the {TAPED_LENGTH.label} must be from {TAPED_LENGTH.minimum:g} to {TAPED_LENGTH.maximum:g} "
                f"{TAPED_LENGTH.unit}"
            )

    @property
    def validation_path(self) -> str:
        if self.validation_kind:
            return self.validation_kind
        return OPERATOR if self.kind == OPERATOR else default_validation_kind(self.kind)

    def _with_operator(self, profile: RobotProfile) -> list[PhasePlan]:
        """Phases the operator drives by hand, with or beside a scheduled one."""
        from labtool.planning.paths import OperatorDrive

        def phase(name: str, kind: str, duration: float, seed: int) -> PhasePlan:
            if kind == OPERATOR:
                return PhasePlan(name, OperatorDrive(profile), follow=False)
            scheduled = phase_plans(
                profile,
                path=kind,
                duration=duration,
                validation=0.0,
                seed=seed,
                follow=self.follow,
                shape=self._shape(),
            )[0]
            return PhasePlan(name, scheduled.schedule, scheduled.follow)

        plans = [phase("identification", self.kind, self.duration, self.seed)]
        if self.validation > 0:
            plans.append(phase("validation", self.validation_path, self.validation, self.seed + 1))
        return plans

    def plans(self, profile: RobotProfile) -> list[PhasePlan]:
        if OPERATOR in (self.kind, self.validation_path):
            return self._with_operator(profile) + self._taped(profile)
        return phase_plans(
            profile,
            path=self.kind,
            duration=self.duration,
            validation_path=self.validation_path,
            validation=self.validation,
            seed=self.seed,
            follow=self.follow,
            shape=self._shape(),
        ) + self._taped(profile)

    def _taped(self, profile: RobotProfile) -> list[PhasePlan]:
        """The straight runs for the tape, forward and back in turn: each starts where the one before
        ended, so they stay on one line and in the camera's view."""
        from labtool.planning.taped import TapedRun
        from labtool.session.format import TAPE_PHASE

        return [
            PhasePlan(TAPE_PHASE, TapedRun(profile, self.taped_length, self.speed, backward=k % 2 == 1))
            for k in range(self.taped_runs)
        ]

    def _shape(self) -> dict[str, Any]:
        return {
            "speed": self.speed,
            "radius": self.radius,
            "side": self.side,
            "bound": self.bound,
            "direction": self.direction,
        }



# The `make demo` experiment: the app's --demo path and the headless demo run both start from it.
DEMO_PLAN = PathPlan(kind="generic", duration=60.0, validation=30.0, seed=0)


def phase_plans(
    profile: RobotProfile,
    *,
    path: str,
    duration: float,
    validation_path: str | None = None,
    validation: float = 60.0,
    seed: int = 0,
    follow: bool = True,
    shape: dict[str, Any] | None = None,
    period: float = 0.06,
) -> list[PhasePlan]:
    """Identification, then (if `validation` > 0) validation on another path with another seed."""
    from labtool.planning.paths import make_path

    shape = dict(shape or {})
    direction = shape.pop("direction", "ccw")
    plans = [
        PhasePlan(
            "identification",
            make_path(path, duration, profile, seed=seed, direction=direction, period=period, **shape),
            follow=follow,
        )
    ]
    if validation > 0:
        kind = validation_path or default_validation_kind(path)
        plans.append(
            PhasePlan(
                "validation",
                make_path(
                    kind,
                    validation,
                    profile,
                    seed=seed + 1,
                    direction="ccw" if kind != path else direction,
                    period=period,
                    **shape,
                ),
                follow=follow,
            )
        )
    return plans
