"""Robot profiles: what labtool knows about a robot model before calibration.

A profile is a TOML file -- shipped ones live in `labtool/kinematics/profiles/`,
each value with its source in a comment -- holding the encoder resolution, the
nominal parameters and the speed units of the robot's commands.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from labtool.errors import BadInput
from labtool.kinematics.params import Params


@dataclass(frozen=True)
class RobotProfile:
    """What labtool knows about a robot model before calibration."""

    model: str
    name: str
    ticks_per_rev: int
    nominal: Params
    speed_unit: float  # rad/s of a wheel per unit of the speed command
    max_units: int
    experiment_max_units: int
    max_accel: float  # rad/s^2 of a wheel
    body_diameter: float

    @property
    def rad_per_tick(self) -> float:
        return 2.0 * math.pi / self.ticks_per_rev


def load_profile(name_or_path: str = "khepera2") -> RobotProfile:
    """A profile shipped with labtool by model name, or a TOML file of the same shape."""
    path = Path(name_or_path)
    try:
        if path.suffix == ".toml" or path.exists():
            text = path.read_text(encoding="utf-8")
            where = str(path)
        else:
            where = f"profile '{name_or_path}'"
            text = (resources.files("labtool.kinematics") / "profiles" / f"{name_or_path}.toml").read_text(
                encoding="utf-8"
            )
    except (OSError, FileNotFoundError):
        raise BadInput(
            f"robot profile '{name_or_path}' not found: give a model name such as 'khepera2' "
            "or the path of a .toml profile"
        ) from None
    try:
        data = tomllib.loads(text)
        ticks = int(data["ticks_per_rev"])
        speed = data["speed"]
        rad_per_tick = 2.0 * math.pi / ticks
        return RobotProfile(
            model=str(data["model"]),
            name=str(data.get("name", data["model"])),
            ticks_per_rev=ticks,
            nominal=Params.from_dict(data["nominal"], where=where),
            speed_unit=float(speed["unit_pulses_per_s"]) * rad_per_tick,
            max_units=int(speed["max_units"]),
            experiment_max_units=int(speed["experiment_max_units"]),
            max_accel=float(speed["max_accel_units_per_s2"])
            * float(speed["unit_pulses_per_s"])
            * rad_per_tick,
            body_diameter=float(data.get("geometry", {}).get("body_diameter", 0.07)),
        )
    except (KeyError, TypeError, ValueError, tomllib.TOMLDecodeError) as exc:
        raise BadInput(f"{where}: not a valid robot profile ({exc}); compare with khepera2.toml") from None
