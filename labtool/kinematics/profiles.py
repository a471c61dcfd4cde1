"""Robot profiles: what labtool knows about a robot model before calibration.

A profile is a TOML file -- shipped ones live in `labtool/kinematics/profiles/`,
each value with its source in a comment; a user's own is any file of the same
shape (docs/profiles.md has the template) -- holding the encoder resolution, the
nominal parameters, the speed units of the robot's commands, the marker's mount
and the driver that talks to the robot. A profile without a driver still serves
`simulate`, `estimate` and imported data.

Ticks per wheel revolution are a real number: a 64-count encoder behind a 43.7:1
gearbox read in quadrature gives 64 * 4 * 43.7 = 11187.2 (or 2796.8 counted on
one edge), so a profile may give the count directly or as its factors.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from labtool.errors import BadInput
from labtool.kinematics.marker import MarkerMount
from labtool.kinematics.params import Params

MAX_PROFILE_BYTES = 1 << 20  # a profile is a few hundred bytes; anything larger is not one
MAX_TICKS = 1e9
DRIVERS = ("khepera2", "none")  # labtool's robot drivers; "none": simulate, estimate and import only


@dataclass(frozen=True)
class RobotProfile:
    """What labtool knows about a robot model before calibration."""

    model: str
    name: str
    ticks_per_rev: float
    nominal: Params
    speed_unit: float  # rad/s of a wheel per unit of the speed command
    max_units: int
    experiment_max_units: int
    max_accel: float  # rad/s^2 of a wheel
    body_diameter: float
    driver: str = "khepera2"
    marker: MarkerMount = field(default_factory=MarkerMount)
    source: str = ""  # the shipped name or the file it was read from

    @property
    def rad_per_tick(self) -> float:
        return 2.0 * math.pi / self.ticks_per_rev

    @property
    def has_driver(self) -> bool:
        return self.driver != "none"


def shipped_profiles() -> list[str]:
    """The model names of the profiles that come with labtool."""
    folder = resources.files("labtool.kinematics") / "profiles"
    return sorted(p.name.removesuffix(".toml") for p in folder.iterdir() if p.name.endswith(".toml"))


def load_profile(name_or_path: str = "khepera2") -> RobotProfile:
    """A profile shipped with labtool by model name, or a TOML file of the same shape."""
    text, where = _profile_text(str(name_or_path))
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise BadInput(f"{where}: not valid TOML ({exc}); docs/profiles.md has a template") from None
    try:
        return _profile(data, where)
    except (KeyError, TypeError, ValueError, OverflowError) as exc:
        what = f"'{exc.args[0]}' is missing" if isinstance(exc, KeyError) else str(exc)
        raise BadInput(
            f"{where}: not a valid robot profile ({what}); docs/profiles.md has a template"
        ) from None


def _profile_text(name_or_path: str) -> tuple[str, str]:
    """The profile's text and how to name it in a message: a shipped name, else a regular file."""
    if name_or_path in shipped_profiles():
        resource = resources.files("labtool.kinematics") / "profiles" / f"{name_or_path}.toml"
        return resource.read_text(encoding="utf-8"), f"profile '{name_or_path}'"
    path = Path(name_or_path)
    if not (path.suffix == ".toml" or "/" in name_or_path or path.exists()):
        raise BadInput(
            f"robot profile '{name_or_path}' not found: give one of {', '.join(shipped_profiles())} "
            "or the path of a .toml profile"
        )
    try:
        if not path.is_file():
            what = "does not exist"
            if path.exists():
                what = "is a folder" if path.is_dir() else "is not a regular file"
            raise BadInput(f"robot profile {path} {what}: give the path of a .toml profile")
        if path.stat().st_size > MAX_PROFILE_BYTES:
            raise BadInput(f"{path} is too large to be a robot profile (a profile is a short TOML file)")
        with open(path, "rb") as fh:  # a regular file: it cannot block
            raw = fh.read(MAX_PROFILE_BYTES + 1)
        return raw.decode("utf-8"), str(path)
    except UnicodeDecodeError:
        raise BadInput(f"{path} is not a text file: give the path of a .toml robot profile") from None
    except OSError as exc:
        raise BadInput(f"robot profile {path} cannot be read ({exc.strerror or exc})") from None


def _number(data: dict[str, Any], key: str, where: str, *, positive: bool = True) -> float:
    value = data[key]
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"{where}{key} must be a number")
    if positive and value <= 0:
        raise ValueError(f"{where}{key} must be positive")
    return float(value)


def _ticks_per_rev(data: dict[str, Any]) -> float:
    """`ticks_per_rev`, or `encoder_cpr` x `quadrature` (1, 2 or 4) x `gear_ratio`."""
    if "ticks_per_rev" in data:
        ticks = _number(data, "ticks_per_rev", "")
    elif "encoder_cpr" in data:
        quadrature = data.get("quadrature", 1)
        if quadrature not in (1, 2, 4) or isinstance(quadrature, bool):
            raise ValueError("quadrature must be 1, 2 or 4 (edges counted per encoder line)")
        gear = _number(data, "gear_ratio", "") if "gear_ratio" in data else 1.0
        ticks = _number(data, "encoder_cpr", "") * quadrature * gear
    else:
        raise ValueError("give ticks_per_rev, or encoder_cpr with quadrature and gear_ratio")
    if ticks > MAX_TICKS:
        raise ValueError(f"{ticks:g} ticks per revolution is more than any encoder gives")
    return int(ticks) if ticks.is_integer() else ticks  # 600, not 600.0, in a manifest


def _profile(data: dict[str, Any], where: str) -> RobotProfile:
    ticks = _ticks_per_rev(data)
    speed = data["speed"]
    unit = _number(speed, "unit_pulses_per_s", "speed.")
    rad_per_tick = 2.0 * math.pi / ticks
    driver = str(data.get("driver", "none"))
    if driver not in DRIVERS:
        raise ValueError(f"driver '{driver}' is unknown; labtool has: {', '.join(DRIVERS)}")
    nominal = Params.from_dict(data["nominal"], where=where)
    if not nominal.is_physical():
        raise ValueError("the nominal radii and wheelbase must be positive lengths in metres")
    geometry = {"body_diameter": 0.07, **data.get("geometry", {})}
    return RobotProfile(
        model=str(data["model"]),
        name=str(data.get("name", data["model"])),
        ticks_per_rev=ticks,
        nominal=nominal,
        speed_unit=unit * rad_per_tick,
        max_units=int(_number(speed, "max_units", "speed.")),
        experiment_max_units=int(_number(speed, "experiment_max_units", "speed.")),
        max_accel=_number(speed, "max_accel_units_per_s2", "speed.") * unit * rad_per_tick,
        body_diameter=_number(geometry, "body_diameter", "geometry."),
        driver=driver,
        marker=MarkerMount.from_dict(data["marker"], where=where) if "marker" in data else MarkerMount(),
        source=where,
    )


def profile_toml(profile: RobotProfile) -> str:
    """The profile as a TOML file of the shipped shape: what the app saves, what `load_profile` reads."""
    unit = profile.speed_unit / profile.rad_per_tick
    m = profile.marker
    lines = [
        f"# Robot profile written by labtool ({profile.source or 'no source'}); docs/profiles.md.",
        f"model = {_toml_string(profile.model)}",
        f"name = {_toml_string(profile.name)}",
        f"driver = {_toml_string(profile.driver)}",
        f"ticks_per_rev = {profile.ticks_per_rev!r}",
        "",
        "[nominal]",
        *(f"{k} = {v!r}" for k, v in profile.nominal.as_dict().items()),
        "",
        "[speed]",
        f"unit_pulses_per_s = {unit!r}",
        f"max_units = {profile.max_units}",
        f"experiment_max_units = {profile.experiment_max_units}",
        f"max_accel_units_per_s2 = {profile.max_accel / profile.speed_unit!r}",
        "",
        "[geometry]",
        f"body_diameter = {profile.body_diameter!r}",
        "",
        "[marker]",
        f"separation = {m.separation!r}",
        f"forward = {m.forward!r}",
        f"left = {m.left!r}",
        f"yaw_deg = {math.degrees(m.yaw)!r}",
        *([f"tag = {_toml_string(m.tag.text)}"] if m.tag is not None else []),
    ]
    return "\n".join(lines) + "\n"


def _toml_string(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'
