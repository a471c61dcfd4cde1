"""diff_drive_controller parameter files (ROS 1 and ROS 2): the wheel radii and wheelbase they configure.

A robot on `diff_drive_controller` already says what it believes its geometry is:
`wheel_separation` and `wheel_radius`, scaled by `wheel_separation_multiplier` and the radius
multipliers. Those effective values are the nominal parameters of the session, so that the
calibration reads as a correction of what the controller uses today. ROS 2 (ros2_controllers)
nests the parameters under `<node>: ros__parameters:` and has `left_/right_wheel_radius_multiplier`;
ROS 1 (ros_controllers) has them directly under the controller's name, and its
`wheel_radius_multiplier`, when set, overrides both per-wheel multipliers (as the controller does).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from labtool.errors import BadInput
from labtool.kinematics.params import Params

KEYS = ("wheel_separation", "wheel_radius")


def _candidates(node: Any, path: tuple[str, ...] = ()) -> list[tuple[str, dict[str, Any]]]:
    """(name, parameters) of every mapping that looks like a diff_drive_controller's parameters."""
    if not isinstance(node, dict):
        return []
    if any(k in node for k in KEYS):
        return [("/".join(path) or "(top level)", node)]
    out = []
    for key, value in node.items():
        # ros__parameters is ROS 2's wrapper, not part of the controller's name.
        out.extend(_candidates(value, path if key == "ros__parameters" else (*path, str(key))))
    return out


def _number(params: dict[str, Any], key: str, default: float | None, where: str) -> float:
    value = params.get(key, default)
    if value is None:
        raise BadInput(
            f"{where} gives no {key} (the controller then reads it from the URDF); give the robot with "
            "--nominal R_RIGHT,R_LEFT,WHEELBASE instead"
        )
    try:
        number = float(value)
    except (TypeError, ValueError):
        number = math.nan
    if not math.isfinite(number) or number <= 0 or isinstance(value, bool):
        raise BadInput(f"{where}: {key} is {value!r}; it must be a positive number")
    return number


def read_controller_yaml(path: Path) -> tuple[Params, dict[str, Any]]:
    """The effective (rR, rL, b) of a parameter file's diff_drive_controller, and where they came from."""
    from ruamel.yaml import YAML, YAMLError

    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise BadInput(f"{path}: cannot be read ({getattr(exc, 'strerror', None) or exc})") from None
    try:
        data = YAML(typ="safe", pure=True).load(text)
    except YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = f" line {mark.line + 1}:" if mark is not None else ""
        raise BadInput(f"{path}:{line} not valid YAML ({getattr(exc, 'problem', None) or exc})") from None
    found = _candidates(data)
    if len(found) > 1:
        typed = [(n, p) for n, p in found if "diff_drive_controller" in str(p.get("type", ""))]
        found = typed or found
    if not found:
        raise BadInput(
            f"{path}: no diff_drive_controller parameters (wheel_separation, wheel_radius) in it; give the "
            "robot with --nominal R_RIGHT,R_LEFT,WHEELBASE or --profile"
        )
    if len(found) > 1:
        raise BadInput(
            f"{path} holds several controllers with wheel parameters ({', '.join(n for n, _ in found)}); "
            "keep only the diff_drive_controller's in the file you give"
        )
    name, params = found[0]
    where = f"{path} ({name})"
    separation = _number(params, "wheel_separation", None, where)
    radius = _number(params, "wheel_radius", None, where)
    sep_mult = _number(params, "wheel_separation_multiplier", 1.0, where)
    if "wheel_radius_multiplier" in params:  # ROS 1: overrides the per-wheel multipliers
        left_mult = right_mult = _number(params, "wheel_radius_multiplier", 1.0, where)
    else:
        left_mult = _number(params, "left_wheel_radius_multiplier", 1.0, where)
        right_mult = _number(params, "right_wheel_radius_multiplier", 1.0, where)
    nominal = Params(radius * right_mult, radius * left_mult, separation * sep_mult)
    info = {
        "file": path.name,
        "controller": name,
        "wheel_radius": radius,
        "wheel_separation": separation,
        "wheel_separation_multiplier": sep_mult,
        "left_wheel_radius_multiplier": left_mult,
        "right_wheel_radius_multiplier": right_mult,
    }
    return nominal, info
