"""The strict session reader: a folder of format version 1 (docs/session-format.md) into `SessionData`.

Reading is tolerant of exactly one thing, a last line cut short by a crash
(it is dropped, with a warning), and strict about everything else: each
problem is a `SessionError` naming the file and line (or key) and saying what
is wrong. Every file is read through `labtool.files.reading` (a regular file
inside the folder, not a link, within its size in `format.LIMITS`), so a
folder from someone else can neither block a read nor fill memory. A session
that says `recording` while no writer holds its lock reads as `interrupted`,
without touching the folder: a read never modifies what the user wrote. The
reader relies only on the format, so it loads folders written by other tools.
"""

from __future__ import annotations

import fcntl
import math
import os
import stat
from pathlib import Path
from typing import Any

import numpy as np

from labtool.errors import BadInput, SessionError
from labtool.files.reading import parse_json, read_json, read_text
from labtool.kinematics.params import PARAM_NAMES, Params
from labtool.session.data import (
    MAX_RATE,
    CommandData,
    Distance,
    EncoderData,
    ImuData,
    Phase,
    PoseData,
    SessionData,
)
from labtool.session.distances import read_distances
from labtool.session.format import (
    CAMERA,
    COMMANDS,
    DISTANCES,
    ENCODERS,
    EVENTS,
    FORMAT,
    FRAMES,
    IMU,
    LIMITS,
    MANIFEST,
    PIXEL_COLUMNS,
    POSE_STATUSES,
    POSES,
    STATUSES,
    VERSION,
    check_session_id,
    is_number,
)
from labtool.session.pose_source import pose_source
from labtool.session.table import Column, Table, read_table
from labtool.session.wheel_noise import wheel_noise

MAX_TICKS_PER_REV = 1e9
# Optional manifest keys labtool uses, and the JSON type each must have when present.
_OPTIONAL_KEYS: dict[str, type | tuple[type, ...]] = {
    "created": str,
    "reason": str,
    "operator": str,
    "notes": str,
    "camera": dict,
    "simulation": dict,
    "software": dict,
    "summary": dict,
}
_JSON_TYPES = {str: "a string", dict: "an object", list: "a list"}

# --------------------------------------------------------------------------- reader


def read_manifest(folder: Path | str) -> dict[str, Any]:
    """The parsed and checked session.json alone (cheap: for listings)."""
    folder = Path(folder)
    path = folder / MANIFEST
    if not folder.is_dir():
        raise SessionError(f"{folder} is not a session folder (no such directory)")
    if not os.path.lexists(path):
        raise SessionError(
            f"{path}: missing; a session folder needs a session.json manifest (is this a session folder?)"
        )
    manifest = _session_file(lambda: read_json(path, limit=LIMITS[MANIFEST], what="manifest", inside=folder))
    if not isinstance(manifest, dict):
        raise SessionError(f"{path}: must hold a JSON object")
    _check_manifest(manifest, path)
    return manifest


def _session_file(read: Any) -> Any:
    """A `BadInput` from labtool.files (a FIFO, a link, too large, not JSON) as the `SessionError` it is."""
    try:
        return read()
    except SessionError:
        raise
    except BadInput as exc:
        raise SessionError(str(exc)) from None


def writer_alive(folder: Path | str) -> bool:
    """True while a process holds the writer's lock on this folder's encoders.csv.

    Opened without blocking and without following a link: a FIFO or a link named encoders.csv
    holds no writer's lock (and the read that follows refuses it with its reason).
    """
    try:
        fd = os.open(Path(folder) / ENCODERS, os.O_RDONLY | os.O_NONBLOCK | os.O_NOFOLLOW | os.O_CLOEXEC)
    except OSError:
        return False
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            return False
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        except OSError:
            return False
        fcntl.flock(fd, fcntl.LOCK_UN)
        return False
    finally:
        os.close(fd)


def effective_status(folder: Path | str, manifest: dict[str, Any]) -> str:
    status = manifest["status"]
    if status == "recording" and not writer_alive(folder):
        return "interrupted"
    return status


def load(folder: Path | str) -> SessionData:
    """Read and check a session folder; raises `SessionError` naming the file and line at fault."""
    folder = Path(folder)
    manifest = read_manifest(folder)
    status = effective_status(folder, manifest)
    warnings: list[str] = []
    if status == "interrupted":
        warnings.append(
            f"session {manifest['id']} was interrupted while recording (no writer is running); "
            "its data up to the interruption is used"
        )

    encoders = _read_encoders(folder, warnings)
    if _present(folder / POSES):
        poses = _read_poses(folder, warnings, pose_source(manifest).heading)
    else:
        empty = np.empty(0)
        poses = PoseData(empty, empty, empty, empty, np.empty(0, dtype="<U8"))
    commands = None
    if _present(folder / COMMANDS):
        table = _table(folder, COMMANDS, {"t": float, "left": int, "right": int}, warnings)
        commands = CommandData(table.columns["t"], table.columns["left"], table.columns["right"])
    frames = None
    if _present(folder / FRAMES):
        table = _table(folder, FRAMES, {"frame": int, "t": float}, warnings)
        frames = (
            np.column_stack([table.columns["frame"], table.columns["t"]]) if len(table) else np.empty((0, 2))
        )
    events = _read_events(folder, warnings) if _present(folder / EVENTS) else ()
    camera = None
    if _present(folder / CAMERA):
        camera = _session_file(
            lambda: read_json(folder / CAMERA, limit=LIMITS[CAMERA], what="camera file", inside=folder)
        )
        if not isinstance(camera, dict):
            raise SessionError(f"{folder / CAMERA}: must hold a JSON object")

    imu = _read_imu(folder, warnings) if _present(folder / IMU) else None
    phases = _build_phases(manifest, status, encoders, folder / MANIFEST, warnings)
    distances = _distances(manifest, encoders, folder / MANIFEST)
    robot = manifest["robot"]
    return SessionData(
        folder=folder,
        manifest=manifest,
        id=manifest["id"],
        status=status,
        ticks_per_rev=robot["ticks_per_rev"],
        nominal=Params.from_dict(robot["nominal"], where=f"{folder / MANIFEST} robot.nominal"),
        phases=phases,
        encoders=encoders,
        poses=poses,
        commands=commands,
        events=events,
        camera=camera,
        frames=frames,
        warnings=tuple(warnings),
        imu=imu,
        distances=distances,
    )


def _present(path: Path) -> bool:
    """Whether anything is there, a dangling link included (the read then refuses it with its reason)."""
    return os.path.lexists(path)


# --------------------------------------------------------------------------- the manifest


def _check_manifest(m: dict[str, Any], path: Path) -> None:
    for key in ("format", "version", "id", "status", "robot", "phases"):
        if key not in m:
            raise SessionError(f"{path}: required key '{key}' is missing (see the session format, version 1)")
    if m["format"] != FORMAT:
        raise SessionError(
            f"{path}: format is {_show(m['format'])}, expected '{FORMAT}': this is not a labtool session"
        )
    if not _is_int(m["version"]) or m["version"] != VERSION:
        raise SessionError(
            f"{path}: format version {_show(m['version'])} is not supported (this labtool reads version "
            f"{VERSION}); upgrade labtool"
        )
    check_session_id(m["id"], where=str(path))
    if not isinstance(m["status"], str) or m["status"] not in STATUSES:
        raise SessionError(
            f"{path}: status {_show(m['status'])} is unknown; expected one of {', '.join(STATUSES)}"
        )
    for key, kind in _OPTIONAL_KEYS.items():
        if key in m and not isinstance(m[key], kind):
            raise SessionError(f"{path}: '{key}' must be {_JSON_TYPES[kind]}, not {_json_type(m[key])}")
    _check_robot(m["robot"], path)
    _check_phases(m["phases"], m["status"], path)
    pose_source(m, where=str(path))
    wheel_noise(m, where=str(path))
    if DISTANCES in m:
        read_distances(m[DISTANCES], str(path))
    simulation = m.get("simulation") or {}
    if "true" in simulation:
        _check_params(simulation["true"], f"{path}: simulation.true")
    camera = m.get("camera") or {}
    if "marker" in camera and not isinstance(camera["marker"], dict):
        raise SessionError(f"{path}: camera.marker must be an object, not {_json_type(camera['marker'])}")


def _check_robot(robot: object, path: Path) -> None:
    if not isinstance(robot, dict):
        raise SessionError(f"{path}: 'robot' must be an object, not {_json_type(robot)}")
    if "ticks_per_rev" not in robot:
        raise SessionError(f"{path}: robot.ticks_per_rev is missing (encoder counts per wheel revolution)")
    ticks = robot["ticks_per_rev"]
    if not is_number(ticks) or not 0 < ticks <= MAX_TICKS_PER_REV:
        raise SessionError(
            f"{path}: robot.ticks_per_rev is {_show(ticks)}; it must be a positive number of encoder "
            f"counts per wheel revolution, at most {MAX_TICKS_PER_REV:g}"
        )
    if not isinstance(robot.get("nominal"), dict):
        raise SessionError(f"{path}: robot.nominal is missing; give r_right, r_left and wheelbase in metres")
    _check_params(robot["nominal"], f"{path}: robot.nominal")


def _check_params(params: object, where: str) -> None:
    """r_right, r_left, wheelbase: positive, finite JSON numbers of metres (not strings, not bools)."""
    if not isinstance(params, dict):
        raise SessionError(f"{where} must be an object with r_right, r_left and wheelbase in metres")
    for name in PARAM_NAMES:
        if name not in params:
            raise SessionError(f"{where}.{name} is missing; give r_right, r_left and wheelbase in metres")
        value = params[name]
        if not is_number(value) or value <= 0:
            raise SessionError(f"{where}.{name} is {_show(value)}; it must be a positive number of metres")


def _check_phases(phases: object, status: str, path: Path) -> None:
    """At least one phase, each named with t0 < t1, in order; only a live last phase may lack t1."""
    if not isinstance(phases, list) or not phases:
        raise SessionError(f"{path}: 'phases' must be a list with at least one phase")
    previous_t1 = -math.inf
    for i, ph in enumerate(phases):
        where = f"{path}: phases[{i}]"
        if not isinstance(ph, dict) or not isinstance(ph.get("name"), str) or not ph["name"]:
            raise SessionError(f"{where} needs a 'name' (a string)")
        where = f"{where} ({ph['name']!r})"
        t0 = ph.get("t0")
        if not is_number(t0):
            raise SessionError(f"{where}: t0 must be a number of session seconds")
        if "t1" in ph or status in ("complete", "aborted") or i < len(phases) - 1:
            t1 = ph.get("t1")
            if not is_number(t1):
                raise SessionError(f"{where}: t1 must be a number of session seconds")
            if not t0 < t1:
                raise SessionError(f"{where}: t0 ({t0}) must be before t1 ({t1})")
        if t0 < previous_t1:
            raise SessionError(f"{where} overlaps the phase before it")
        previous_t1 = ph.get("t1", t0)
        if "path" in ph:
            if not isinstance(ph["path"], dict):
                raise SessionError(f"{where}: 'path' must be an object, not {_json_type(ph['path'])}")
            if "kind" in ph["path"] and not isinstance(ph["path"]["kind"], str):
                raise SessionError(
                    f"{where}: path.kind must be a string, not {_json_type(ph['path']['kind'])}"
                )


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _json_type(value: object) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true/false"
    if isinstance(value, int | float):
        return "a number"
    return _JSON_TYPES.get(type(value), type(value).__name__)


def _show(value: object) -> str:
    """A value quoted in a message: short, and escaped (repr) so that no control character gets out."""
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _build_phases(
    manifest: dict[str, Any], status: str, encoders: EncoderData, path: Path, warnings: list[str]
) -> tuple[Phase, ...]:
    end_of_data = float(encoders.t[-1]) if len(encoders) else -math.inf
    out = []
    for raw in manifest["phases"]:
        t0 = float(raw["t0"])
        if "t1" in raw:
            t1 = float(raw["t1"])
        else:  # the phase that was being recorded: it ends with the data
            t1 = end_of_data
            if t1 <= t0:
                warnings.append(f"phase {raw['name']!r} was started but holds no data; it is left out")
                continue
        inside = int(np.count_nonzero((encoders.t >= t0) & (encoders.t <= t1)))
        if inside < 2 and status != "complete":
            # A run stopped (or killed) right after a phase began: the phase is real but empty.
            warnings.append(
                f"phase {raw['name']!r} holds no data (the run ended as it began); it is left out"
            )
            continue
        if inside < 2:
            raise SessionError(
                f"{path}: phase {raw['name']!r} ({t0:g} s to {t1:g} s) lies outside the data in "
                f"{ENCODERS} ({_span(encoders.t)}); fix the phase times or the data"
            )
        info = {k: v for k, v in raw.items() if k not in ("name", "t0", "t1", "path")}
        out.append(Phase(raw["name"], t0, t1, dict(raw.get("path") or {}), info))
    if not out:
        raise SessionError(f"{path}: no phase holds any data; the session is empty")
    return tuple(out)


def _span(t: np.ndarray) -> str:
    return "no rows" if t.size == 0 else f"{t[0]:g} s to {t[-1]:g} s"


# --------------------------------------------------------------------------- the tables


def _table(
    folder: Path,
    name: str,
    required: dict[str, type],
    warnings: list[str],
    *,
    optional: dict[str, type] | None = None,
    may_be_empty: tuple[str, ...] = (),
    choices: dict[str, tuple[str, ...]] | None = None,
) -> Table:
    """One CSV file of the folder, parsed and checked: rows in time order (column `t`)."""
    spec = {c: Column(kind, may_be_empty=True) for c, kind in (optional or {}).items()}
    for c, kind in required.items():
        spec[c] = Column(
            kind, required=True, may_be_empty=c in may_be_empty, choices=(choices or {}).get(c, ())
        )
    path = folder / name
    if name != ENCODERS and _header_never_written(path):
        # A writer creates a stream's file before its header reaches the disk: a crash (or a full
        # disk) in between leaves it without even that, and the file has no rows to read.
        warnings.append(
            f"{name}: holds not even its header (cut short by an interrupted write); no rows read"
        )
        spec = {c: col for c, col in spec.items() if col.required}
        return Table(path, {c: _empty(col.kind) for c, col in spec.items()})
    table = _session_file(lambda: read_table(path, spec, warnings, limit=LIMITS[name], inside=folder))
    _check_time_order(table, table.columns["t"])
    return table


def _header_never_written(path: Path) -> bool:
    try:
        info = os.lstat(path)
    except OSError:
        return False
    return stat.S_ISREG(info.st_mode) and info.st_size == 0


def _empty(kind: type) -> np.ndarray:
    return np.empty(0, dtype=np.int64 if kind is int else "<U8" if kind is str else np.float64)


def _read_encoders(folder: Path, warnings: list[str]) -> EncoderData:
    if not _present(folder / ENCODERS):
        raise SessionError(f"{folder / ENCODERS}: missing; every session needs its raw encoder readings")
    table = _table(
        folder, ENCODERS, {"t": float, "left": int, "right": int}, warnings, optional={"rtt": float}
    )
    c = table.columns
    extra = {k: v for k, v in c.items() if k not in {"t", "left", "right", "rtt"}}
    return EncoderData(c["t"], c["left"], c["right"], c.get("rtt"), extra)


def _read_poses(folder: Path, warnings: list[str], heading: bool = True) -> PoseData:
    table = _table(
        folder,
        POSES,
        {"t": float, "x": float, "y": float, "theta": float, "status": str},
        warnings,
        optional=dict.fromkeys(PIXEL_COLUMNS, float),
        may_be_empty=("x", "y", "theta"),
        choices={"status": POSE_STATUSES},
    )
    c = table.columns
    _check_pose_values(table, c["status"] == "ok", heading)
    pixels = None
    if all(name in c for name in PIXEL_COLUMNS):
        pixels = np.column_stack([c[name] for name in PIXEL_COLUMNS])
    known = {"t", "x", "y", "theta", "status", *PIXEL_COLUMNS}
    extra = {k: v for k, v in c.items() if k not in known}
    return PoseData(c["t"], c["x"], c["y"], c["theta"], c["status"], pixels, extra)


def _read_imu(folder: Path, warnings: list[str]) -> ImuData:
    """imu.csv: t and yaw_rate (rad/s) required and finite, yaw (rad) optional and empty where not given."""
    table = _table(folder, IMU, {"t": float, "yaw_rate": float}, warnings, optional={"yaw": float})
    c = table.columns
    bad = ~np.isfinite(c["yaw_rate"])
    if bad.any():
        row = int(np.argmax(bad))
        raise SessionError(f"{table.path}: line {table.line(row)}: yaw_rate must be a number of rad/s")
    # A rate no robot turns at is a glitch of the gyro's link: dropped as the importers drop it, and said.
    wild = np.abs(c["yaw_rate"]) > MAX_RATE
    if wild.any():
        warnings.append(
            f"{table.path}: {int(wild.sum())} of {wild.size} yaw rates exceed {MAX_RATE:.0f} rad/s, faster "
            f"than a robot turns (first at line {table.line(int(np.argmax(wild)))}); they were left out"
        )
    keep = ~wild
    yaw = c.get("yaw")
    return ImuData(c["t"][keep], c["yaw_rate"][keep], None if yaw is None else yaw[keep])


def _distances(manifest: dict[str, Any], encoders: EncoderData, path: Path) -> tuple[Distance, ...]:
    """The tape-measured runs of the manifest, each inside the encoder data (a run the wheels did not see
    cannot be used)."""
    if DISTANCES not in manifest:
        return ()
    out = read_distances(manifest[DISTANCES], str(path))
    for i, d in enumerate(out):
        if not len(encoders) or d.t0 < encoders.t[0] or d.t1 > encoders.t[-1]:
            raise SessionError(
                f"{path}: distances[{i}] ({d.t0:g} s to {d.t1:g} s) lies outside the data in {ENCODERS} "
                f"({_span(encoders.t)}); fix its times (session seconds)"
            )
    return out


def _check_pose_values(table: Table, ok: np.ndarray, heading: bool = True) -> None:
    """An ok pose has finite x, y, theta; the others are NaN whatever the file held. A stream of
    positions only (`pose_source.heading` false, or theta empty in every ok row) has theta NaN."""
    theta = table.columns["theta"]
    if not heading or (ok.any() and not np.isfinite(theta[ok]).any()):
        theta[:] = np.nan
        names: tuple[str, ...] = ("x", "y")
    else:
        names = ("x", "y", "theta")
    for name in names:
        values = table.columns[name]
        bad = ok & ~np.isfinite(values)
        if bad.any():
            row = int(np.argmax(bad))
            raise SessionError(f"{table.path}: line {table.line(row)}: an 'ok' pose needs a finite {name}")
        values[~ok] = np.nan


def _check_time_order(table: Table, t: np.ndarray) -> None:
    if t.size > 1:
        back = np.diff(t) < 0
        if back.any():
            i = int(np.argmax(back)) + 1
            raise SessionError(
                f"{table.path}: line {table.line(i)}: time goes backwards ({t[i - 1]:g} s, then {t[i]:g} s); "
                "rows must be in time order"
            )


# --------------------------------------------------------------------------- events


def _read_events(folder: Path, warnings: list[str]) -> tuple[dict[str, Any], ...]:
    """One JSON object per line, each with a `kind` (a string) and a `t` (a number of seconds)."""
    path = folder / EVENTS
    text = _session_file(lambda: read_text(path, limit=LIMITS[EVENTS], what="event log", inside=folder))
    if "\n" not in text and "\r" in text:
        raise SessionError(
            f"{path}: its lines end in a carriage return alone (CR); save it with LF (or CR LF) line ends"
        )
    lines = text.split("\n")
    if lines[-1] == "":
        lines.pop()
    else:
        warnings.append(
            f"{path.name}: ignored its last line (line {len(lines)}), cut short by an interrupted write"
        )
        lines.pop()
    events = []
    for lineno, line in enumerate(lines, start=1):
        line = line.removesuffix("\r")
        if not line.strip():
            continue
        where = f"{path}: line {lineno}"
        record = _session_file(lambda line=line, where=where: parse_json(line, where))
        if not isinstance(record, dict) or not isinstance(record.get("kind"), str) or not record["kind"]:
            raise SessionError(f"{where}: an event is an object with a 'kind' (a string) and 't'")
        if not is_number(record.get("t")):
            raise SessionError(f"{where}: the event's t is {_show(record.get('t'))}, not a number of seconds")
        events.append(record)
    return tuple(events)
