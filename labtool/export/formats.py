"""Exports: the calibration in the form another tool reads (ROS, MATLAB, a report, spreadsheets).

Formats are entries of `FORMATS`; adding one is writing a function that takes
the results object (as in results.json), the output path, the method and the
session folder, and registering it with its default file name. Exports use the
session's results.json when there is one (checked: `labtool.session.results`),
else estimate first, without writing results.json: an export writes its own output
and nothing else. `labtool export` and the TUI both call `export()`.

A format's function writes by name wherever it is told to; `export()` tells it a path
in a private folder (`labtool.files.writing.staged`) and moves the result into the
session folder or to --out, so no format can be made to write through a link planted
in a folder from someone else.
"""

from __future__ import annotations

import math
import textwrap
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from labtool import __version__
from labtool.errors import BadInput, NotIdentifiable
from labtool.export.odometry_noise import NO_VALIDATION, WINDOW, OdometryNoise, Unmeasured, odometry_noise
from labtool.export.tables import wheelbase_label
from labtool.files.writing import staged
from labtool.session.wheel_noise import wheel_noise


@dataclass(frozen=True)
class ExportFormat:
    default_name: str
    write: Callable[[dict[str, Any], Path, str, Path], None]  # (results object, path, method, session)
    help: str


def _method(results: dict[str, Any], method: str | None) -> tuple[str, dict[str, Any]]:
    name = method or results.get("default")
    methods = results.get("methods") or {}
    if not name or name not in methods or "r_right" not in methods[name]:
        usable = [k for k, v in methods.items() if "r_right" in v]
        raise BadInput(
            f"no physical estimate '{name}' in the results of session {results.get('session')}; "
            f"choose --method from: {', '.join(usable) or 'none'}"
        )
    return name, methods[name]


COMMENT_WIDTH = 92  # characters of a comment's text after its indent and '# '


def _yaml_float(value: float) -> str:
    """A float that YAML 1.1 (ROS 1's rosparam) reads as one too: a point and a signed exponent."""
    return f"{value:.4e}"


def _noise_lines(noise: OdometryNoise | Unmeasured | None, indent: str) -> list[str]:
    """The covariance parameters and the comment that says what they are (export/odometry_noise.py), or
    the comment that says why the session could not measure them (None: nothing was measured)."""
    if not isinstance(noise, OdometryNoise):
        reason = noise.reason if noise is not None else NO_VALIDATION
        text = f"pose_covariance_diagonal and twist_covariance_diagonal are not set: {reason}."
        return [f"{indent}# {line}" for line in textwrap.wrap(text, COMMENT_WIDTH)]
    deg = math.degrees
    kind = "measured" if noise.measured else "an upper bound"
    pose = ", ".join(_yaml_float(v) for v in noise.pose_diagonal())
    twist = ", ".join(_yaml_float(v) for v in noise.twist_diagonal())
    return [
        f"{indent}# Odometry noise, {kind} from {noise.source}:",
        f"{indent}# wheel slip {noise.slip:.2g} m/√m of wheel travel. Per metre driven the path gains "
        f"±{math.sqrt(noise.path_per_metre) * 1000:.2g} mm",
        f"{indent}# and the heading ±{deg(math.sqrt(noise.heading_per_metre)):.2g}°; per radian turned on "
        f"the spot the heading ±{deg(math.sqrt(noise.heading_per_radian)):.2g}°.",
        f"{indent}# pose_covariance_diagonal: variance added per metre driven (x, y) and per radian turned",
        f"{indent}# (yaw); z, roll, pitch are not measured (1e6). twist_covariance_diagonal: velocities",
        f"{indent}# averaged over {WINDOW:g} s (velocity_rolling_window_size 10 at 50 Hz) at this session's",
        f"{indent}# wheel speed; multiply by {WINDOW:g} s / your window.",
        f"{indent}pose_covariance_diagonal: [{pose}]",
        f"{indent}twist_covariance_diagonal: [{twist}]",
    ]


def _calibration_header(results: dict[str, Any], name: str, m: dict[str, Any]) -> list[str]:
    std = m.get("std") or {}

    def mm(key: str) -> str:
        s = std.get(key)
        return f"{m[key] * 1000:.4f} mm" + (f" ± {s * 1000:.4f}" if s is not None else "")

    return [
        f"# Odometry calibration by labtool {__version__}: session {results['session']}, method {name}",
        f"# r_right = {mm('r_right')}, r_left = {mm('r_left')}, {wheelbase_label(results)} = "
        f"{mm('wheelbase')}",
    ]


def _configured(results: dict[str, Any], robot: dict[str, Any] | None) -> tuple[float, float, list[str]]:
    """(wheel_radius, wheel_separation) the multipliers are relative to, and what to say about them.

    A session imported with `--from-yaml` keeps the controller's own wheel_radius and
    wheel_separation (manifest `robot.diff_drive_controller`): the multipliers are on those, so
    that they replace the file's; otherwise on the session's nominal values. Wheels averaged per
    side (a skid-steer, manifest `source.wheels.wheels_per_side`) make the wheelbase the effective
    one, which is what wheel_separation * wheel_separation_multiplier must be for such a robot.
    """
    robot = robot or {}
    nominal = results["nominal"]
    radius = 0.5 * (nominal["r_right"] + nominal["r_left"])
    sep = nominal["wheelbase"]
    notes = []
    controller = robot.get("diff_drive_controller")
    if isinstance(controller, dict) and controller.get("wheel_separation") and controller.get("wheel_radius"):
        radius, sep = float(controller["wheel_radius"]), float(controller["wheel_separation"])
        notes.append(
            f"# The multipliers are relative to {controller.get('file', 'the controller file')}'s own"
        )
        notes.append("# wheel_radius and wheel_separation: they replace the file's multipliers.")
    if robot.get("wheels_per_side"):
        left, right = robot["wheels_per_side"]
        notes.append(
            f"# {left} left and {right} right wheels averaged: the wheelbase is the effective wheelbase"
        )
        notes.append("# (a skid-steer's turning, wider than the track), which wheel_separation *")
        notes.append(
            f"# wheel_separation_multiplier must be: the multiplier is it over the configured {sep:.6g} m."
        )
    return radius, sep, notes


def ros_yaml_text(
    results: dict[str, Any],
    method: str | None = None,
    node: str = "diff_drive_controller",
    noise: OdometryNoise | Unmeasured | None = None,
    robot: dict[str, Any] | None = None,
) -> str:
    """ros2_controllers diff_drive_controller parameters: configured values, multipliers on them, noise.

    `robot` is what the session's manifest says of the robot (`_session_robot`), if known.
    """
    name, m = _method(results, method)
    radius, sep, notes = _configured(results, robot)
    return "\n".join(
        [
            *_calibration_header(results, name, m),
            *notes,
            "# diff_drive_controller uses wheel_radius * {left,right}_wheel_radius_multiplier and",
            "# wheel_separation * wheel_separation_multiplier; the nominal values are kept so that the",
            "# multipliers show the correction. The wheelbase is the effective one, which odometry needs.",
            f"{node}:",
            "  ros__parameters:",
            f"    wheel_separation: {sep:.6g}",
            f"    wheel_radius: {radius:.6g}",
            f"    wheel_separation_multiplier: {m['wheelbase'] / sep:.6f}",
            f"    left_wheel_radius_multiplier: {m['r_left'] / radius:.6f}",
            f"    right_wheel_radius_multiplier: {m['r_right'] / radius:.6f}",
            *_noise_lines(noise, "    "),
            "",
        ]
    )


def ros1_yaml_text(
    results: dict[str, Any],
    method: str | None = None,
    node: str = "diff_drive_controller",
    noise: OdometryNoise | Unmeasured | None = None,
    robot: dict[str, Any] | None = None,
) -> str:
    """ROS 1 (ros_controllers) diff_drive_controller parameters, with the per-wheel radius multipliers."""
    name, m = _method(results, method)
    radius, sep, notes = _configured(results, robot)
    mean = 0.5 * (m["r_right"] + m["r_left"]) / radius
    return "\n".join(
        [
            *_calibration_header(results, name, m),
            *notes,
            "# ROS 1 diff_drive_controller (ros_controllers) uses wheel_radius * {left,right}_wheel_",
            "# radius_multiplier and wheel_separation * wheel_separation_multiplier. The per-wheel",
            "# multipliers exist from ros_controllers 0.14.0 on (Melodic, Noetic); a wheel_radius_multiplier",
            "# overrides both, so it is left out. Kinetic (before 0.14) has only wheel_radius_multiplier:",
            "# use the commented line there instead, which cannot tell the two radii apart (their mean).",
            f"{node}:  # your controller's name",
            "  type: diff_drive_controller/DiffDriveController",
            f"  wheel_separation: {sep:.6g}",
            f"  wheel_radius: {radius:.6g}",
            f"  wheel_separation_multiplier: {m['wheelbase'] / sep:.6f}",
            f"  left_wheel_radius_multiplier: {m['r_left'] / radius:.6f}",
            f"  right_wheel_radius_multiplier: {m['r_right'] / radius:.6f}",
            f"  # wheel_radius_multiplier: {mean:.6f}  # ros_controllers < 0.14 only",
            *_noise_lines(noise, "  "),
            "",
        ]
    )


def session_noise(results: dict[str, Any], method: str | None, session: Path) -> OdometryNoise | Unmeasured:
    """The odometry noise of the session's estimate (export/odometry_noise.py), or why the session could
    not measure it, for the ROS exports."""
    from labtool.session.reader import load

    name, _ = _method(results, method)
    return odometry_noise(results, load(session), name)


def _session_robot(session: Path) -> dict[str, Any]:
    """The manifest's robot, with the wheels per side of an import that averaged them."""
    from labtool.session.reader import read_manifest

    manifest = read_manifest(session)
    robot = dict(manifest.get("robot") or {})
    wheels = wheel_noise(manifest, where=str(session))  # [left, right], or as early CSV imports wrote it
    if wheels.averaged:
        robot["wheels_per_side"] = list(wheels.wheels_per_side)
    return robot


TEXT_FORMATS: dict[str, Callable[..., str]] = {"ros-yaml": ros_yaml_text, "ros1-yaml": ros1_yaml_text}


def export_text(folder: Path, fmt: str, method: str | None = None) -> str:
    """A text format as a string (for `--out -`)."""
    if fmt not in TEXT_FORMATS:
        raise BadInput(f"--out - (stdout) works for text formats only ({', '.join(TEXT_FORMATS)}), not {fmt}")
    results = load_results(folder)
    noise = session_noise(results, method, folder)
    return TEXT_FORMATS[fmt](results, method, noise=noise, robot=_session_robot(folder))


def _write_ros_yaml(results: dict[str, Any], path: Path, method: str, session: Path) -> None:
    path.write_text(
        ros_yaml_text(
            results, method, noise=session_noise(results, method, session), robot=_session_robot(session)
        ),
        encoding="utf-8",
    )


def _write_ros1_yaml(results: dict[str, Any], path: Path, method: str, session: Path) -> None:
    path.write_text(
        ros1_yaml_text(
            results, method, noise=session_noise(results, method, session), robot=_session_robot(session)
        ),
        encoding="utf-8",
    )


def _matlab(value: Any) -> Any:
    """JSON values to what scipy.io.savemat stores: structs, arrays, cell arrays; None as NaN."""
    import numpy as np

    if isinstance(value, dict):
        return {str(k): _matlab(v) for k, v in value.items()}
    if isinstance(value, list):
        if all(isinstance(v, int | float) or v is None for v in value) or (
            value and all(isinstance(v, list) for v in value)
        ):
            try:
                return np.array(_matlab_numbers(value), dtype=float)
            except (TypeError, ValueError):
                pass
        cell = np.empty(len(value), dtype=object)
        for i, v in enumerate(value):
            cell[i] = _matlab(v)
        return cell
    if value is None:
        return math.nan
    return value


def _matlab_numbers(value: Any) -> Any:
    if isinstance(value, list):
        return [_matlab_numbers(v) for v in value]
    return math.nan if value is None else value


def _write_mat(results: dict[str, Any], path: Path, method: str, session: Path) -> None:
    from scipy.io import savemat

    name, m = _method(results, method)
    data = {
        "session": results["session"],
        "method": name,
        "r_right": m["r_right"],
        "r_left": m["r_left"],
        "wheelbase": m["wheelbase"],
        "cov": m.get("cov"),
        "nominal": results["nominal"],
        "results": results,
    }
    savemat(path, _matlab(data), long_field_names=True, do_compression=True)


def _session_results(session: Path) -> tuple[Any, Any]:
    """The session and its full results (time series included), for the formats that draw or tabulate."""
    from labtool.estimation import estimate_session
    from labtool.session.reader import load

    data = load(session)
    results = estimate_session(data)
    if not results.ok:
        raise NotIdentifiable(results.message)
    return data, results


def _write_report(results: dict[str, Any], path: Path, method: str, session: Path) -> None:
    from labtool.export.report import write_report

    write_report(*_session_results(session), path)


def _write_csv(results: dict[str, Any], path: Path, method: str, session: Path) -> None:
    from labtool.export.spreadsheet import write_csv_export

    write_csv_export(*_session_results(session), path)


FORMATS: dict[str, ExportFormat] = {
    "ros-yaml": ExportFormat("odometry.ros.yaml", _write_ros_yaml, "ros2_controllers diff_drive_controller"),
    "ros1-yaml": ExportFormat(
        "odometry.ros1.yaml", _write_ros1_yaml, "ROS 1 ros_controllers diff_drive_controller"
    ),
    "mat": ExportFormat("results.mat", _write_mat, "MATLAB .mat (scipy.io), every method and validation"),
    "report": ExportFormat("report.html", _write_report, "HTML report with the figures, self-contained"),
    "csv": ExportFormat("export", _write_csv, "a folder with parameters.csv and trajectory.csv"),
}


def load_results(folder: Path) -> dict[str, Any]:
    """The session's results.json (checked), or a fresh estimate when there is none; nothing is written.

    A results.json that is there but damaged is an error naming its key, not silently replaced.
    """
    from labtool.session.reader import load, read_manifest
    from labtool.session.results import read_results

    manifest = read_manifest(folder)  # the folder must be a session, whatever results.json says
    obj = read_results(folder)
    if obj is not None:
        if obj["session"] != manifest["id"]:
            raise BadInput(
                f"{folder / 'results.json'}: holds the results of session {obj['session']}, not of "
                f"{manifest['id']}; delete it or run `labtool estimate` to write it again"
            )
        return obj
    from labtool.estimation import estimate_session

    results = estimate_session(load(folder))
    if not results.ok:
        raise NotIdentifiable(results.message)
    return results.to_json()


def export(folder: Path, fmt: str, out: Path | None = None, method: str | None = None) -> Path:
    """Write `fmt` for the session in `folder` (by default inside it); the path written."""
    if fmt not in FORMATS:
        raise BadInput(f"unknown export format '{fmt}'; choose one of {', '.join(FORMATS)}")
    spec = FORMATS[fmt]
    results = load_results(folder)
    path = out or folder / spec.default_name
    with staged(path, inside=None if out else folder) as work:
        try:
            spec.write(results, work, method, folder)
        except OSError as exc:
            raise BadInput(f"could not write {path}: {exc.strerror or exc}; choose another --out") from None
    return path
