"""The strict session reader: a folder of format version 1 (docs/session-format.md) into `SessionData`.

Reading is tolerant of exactly one thing, a last line cut short by a crash
(it is dropped, with a warning), and strict about everything else: each
problem is a `SessionError` naming the file and line and saying what is wrong.
A session that says `recording` while no writer holds its lock reads as
`interrupted`, without touching the folder: a read never modifies what the
user wrote. The reader relies only on the format, so it loads folders written
by other tools.
"""

from __future__ import annotations

import csv
import fcntl
import json
import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from labtool.errors import SessionError
from labtool.kinematics.params import Params
from labtool.session.data import CommandData, EncoderData, Phase, PoseData, SessionData
from labtool.session.format import (
    CAMERA,
    COMMANDS,
    ENCODERS,
    EVENTS,
    FORMAT,
    FRAMES,
    MANIFEST,
    PIXEL_COLUMNS,
    POSE_STATUSES,
    POSES,
    STATUSES,
    VERSION,
    check_session_id,
)

# --------------------------------------------------------------------------- reader


def read_manifest(folder: Path | str) -> dict[str, Any]:
    """The parsed and checked session.json alone (cheap: for listings)."""
    folder = Path(folder)
    path = folder / MANIFEST
    if not folder.is_dir():
        raise SessionError(f"{folder} is not a session folder (no such directory)")
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise SessionError(
            f"{path}: missing; a session folder needs a session.json manifest (is this a session folder?)"
        ) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SessionError(f"{path}: cannot be read ({exc})") from None
    try:
        manifest = json.loads(text)
    except json.JSONDecodeError as exc:
        raise SessionError(f"{path}: line {exc.lineno}: not valid JSON ({exc.msg})") from None
    if not isinstance(manifest, dict):
        raise SessionError(f"{path}: must hold a JSON object")
    _check_manifest(manifest, path)
    return manifest


def writer_alive(folder: Path | str) -> bool:
    """True while a process holds the writer's lock on this folder's encoders.csv."""
    try:
        fh = open(Path(folder) / ENCODERS, "rb")  # noqa: SIM115 - the lock needs the raw descriptor
    except OSError:
        return False
    with fh:
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        except OSError:
            return False
        fcntl.flock(fh.fileno(), fcntl.LOCK_UN)
        return False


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

    encoders = _read_encoders(folder / ENCODERS, warnings)
    poses_path = folder / POSES
    if poses_path.exists():
        poses = _read_poses(poses_path, warnings)
    else:
        empty = np.empty(0)
        poses = PoseData(empty, empty, empty, empty, np.empty(0, dtype="<U8"))
    commands = None
    if (folder / COMMANDS).exists():
        table = _read_csv(folder / COMMANDS, {"t": float, "left": int, "right": int}, warnings)
        commands = CommandData(table["t"], table["left"], table["right"])
    frames = None
    if (folder / FRAMES).exists():
        table = _read_csv(folder / FRAMES, {"frame": int, "t": float}, warnings, time_column="t")
        frames = np.column_stack([table["frame"], table["t"]]) if len(table["t"]) else np.empty((0, 2))
    events = _read_events(folder / EVENTS, warnings) if (folder / EVENTS).exists() else ()
    camera = None
    if (folder / CAMERA).exists():
        try:
            camera = json.loads((folder / CAMERA).read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise SessionError(f"{folder / CAMERA}: not valid JSON ({exc})") from None
        if not isinstance(camera, dict):
            raise SessionError(f"{folder / CAMERA}: must hold a JSON object")

    phases = _build_phases(manifest, status, encoders, folder / MANIFEST, warnings)
    robot = manifest["robot"]
    return SessionData(
        folder=folder,
        manifest=manifest,
        id=manifest["id"],
        status=status,
        ticks_per_rev=int(robot["ticks_per_rev"]),
        nominal=Params.from_dict(robot["nominal"], where=f"{folder / MANIFEST} robot.nominal"),
        phases=phases,
        encoders=encoders,
        poses=poses,
        commands=commands,
        events=events,
        camera=camera,
        frames=frames,
        warnings=tuple(warnings),
    )


def _check_manifest(m: dict[str, Any], path: Path) -> None:
    for key in ("format", "version", "id", "status", "robot", "phases"):
        if key not in m:
            raise SessionError(f"{path}: required key '{key}' is missing (see the session format, version 1)")
    if m["format"] != FORMAT:
        raise SessionError(
            f"{path}: format is {m['format']!r}, expected '{FORMAT}': this is not a labtool session"
        )
    if m["version"] != VERSION:
        raise SessionError(
            f"{path}: format version {m['version']!r} is not supported (this labtool reads version "
            f"{VERSION}); upgrade labtool"
        )
    check_session_id(m["id"], where=str(path))
    if m["status"] not in STATUSES:
        raise SessionError(
            f"{path}: status {m['status']!r} is unknown; expected one of {', '.join(STATUSES)}"
        )
    _check_robot(m["robot"], path)
    _check_phases(m["phases"], m["status"], path)


def _check_robot(robot: object, path: Path) -> None:
    if not isinstance(robot, dict):
        raise SessionError(f"{path}: 'robot' must be an object")
    ticks = robot.get("ticks_per_rev")
    if isinstance(ticks, bool) or not isinstance(ticks, int) or ticks <= 0:
        raise SessionError(
            f"{path}: robot.ticks_per_rev must be a positive integer (pulses per wheel revolution)"
        )
    nominal = robot.get("nominal")
    if not isinstance(nominal, dict):
        raise SessionError(f"{path}: robot.nominal is missing; give r_right, r_left and wheelbase in metres")
    params = Params.from_dict(nominal, where=f"{path} robot.nominal")
    if not params.is_physical():
        raise SessionError(f"{path}: robot.nominal values must be positive, finite lengths in metres")


def _check_phases(phases: object, status: str, path: Path) -> None:
    """At least one phase, each named with t0 < t1, in order; only a live last phase may lack t1."""
    if not isinstance(phases, list) or not phases:
        raise SessionError(f"{path}: 'phases' must be a list with at least one phase")
    previous_t1 = -math.inf
    for i, ph in enumerate(phases):
        where = f"{path}: phases[{i}]"
        if not isinstance(ph, dict) or not isinstance(ph.get("name"), str) or not ph["name"]:
            raise SessionError(f"{where} needs a 'name'")
        where = f"{where} ('{ph['name']}')"
        t0 = ph.get("t0")
        if not _is_number(t0):
            raise SessionError(f"{where}: t0 must be a number of session seconds")
        if "t1" in ph or status in ("complete", "aborted") or i < len(phases) - 1:
            t1 = ph.get("t1")
            if not _is_number(t1):
                raise SessionError(f"{where}: t1 must be a number of session seconds")
            if not t0 < t1:
                raise SessionError(f"{where}: t0 ({t0}) must be before t1 ({t1})")
        if t0 < previous_t1:
            raise SessionError(f"{where} overlaps the phase before it")
        previous_t1 = ph.get("t1", t0)
        if "path" in ph and not isinstance(ph["path"], dict):
            raise SessionError(f"{where}: 'path' must be an object")


def _is_number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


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
                warnings.append(f"phase '{raw['name']}' was started but holds no data; it is left out")
                continue
        inside = int(np.count_nonzero((encoders.t >= t0) & (encoders.t <= t1)))
        if inside < 2 and status != "complete":
            # A run stopped (or killed) right after a phase began: the phase is real but empty.
            warnings.append(
                f"phase '{raw['name']}' holds no data (the run ended as it began); it is left out"
            )
            continue
        if inside < 2:
            raise SessionError(
                f"{path}: phase '{raw['name']}' ({t0:g} s to {t1:g} s) lies outside the data in "
                f"{ENCODERS} ({_span(encoders.t)}); fix the phase times or the data"
            )
        info = {k: v for k, v in raw.items() if k not in ("name", "t0", "t1", "path")}
        out.append(Phase(raw["name"], t0, t1, dict(raw.get("path") or {}), info))
    if not out:
        raise SessionError(f"{path}: no phase holds any data; the session is empty")
    return tuple(out)


def _span(t: np.ndarray) -> str:
    return "no rows" if t.size == 0 else f"{t[0]:g} s to {t[-1]:g} s"


def _read_encoders(path: Path, warnings: list[str]) -> EncoderData:
    if not path.exists():
        raise SessionError(f"{path}: missing; every session needs its raw encoder readings")
    table = _read_csv(path, {"t": float, "left": int, "right": int}, warnings, optional={"rtt": float})
    known = {"t", "left", "right", "rtt"}
    extra = {k: v for k, v in table.items() if k not in known}
    return EncoderData(table["t"], table["left"], table["right"], table.get("rtt"), extra)


def _read_poses(path: Path, warnings: list[str]) -> PoseData:
    optional: dict[str, type] = dict.fromkeys(PIXEL_COLUMNS, float)
    table = _read_csv(
        path,
        {"t": float, "x": float, "y": float, "theta": float, "status": str},
        warnings,
        optional=optional,
        pose_rows=True,
    )
    pixels = None
    if all(c in table for c in PIXEL_COLUMNS):
        pixels = np.column_stack([table[c] for c in PIXEL_COLUMNS])
    known = {"t", "x", "y", "theta", "status", *PIXEL_COLUMNS}
    extra = {k: v for k, v in table.items() if k not in known}
    return PoseData(table["t"], table["x"], table["y"], table["theta"], table["status"], pixels, extra)


def _read_events(path: Path, warnings: list[str]) -> tuple[dict[str, Any], ...]:
    lines = _read_lines(path, warnings)
    events = []
    for lineno, line in lines:
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except json.JSONDecodeError as exc:
            raise SessionError(f"{path}: line {lineno}: not valid JSON ({exc.msg})") from None
        if not isinstance(record, dict) or "kind" not in record:
            raise SessionError(f"{path}: line {lineno}: an event is an object with 'kind' and 't'")
        events.append(record)
    return tuple(events)


def _read_text(path: Path, warnings: list[str]) -> str:
    """A text file's content, without a last line cut short by a crash (a warning says so)."""
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise SessionError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise SessionError(f"{path}: line {line}: not UTF-8 text") from None
    if text.startswith("\ufeff"):
        text = text[1:]
    if text and not text.endswith("\n"):
        cut = text.rfind("\n") + 1
        warnings.append(
            f"{path.name}: ignored its last line (line {text.count(chr(10)) + 1}), cut short by an "
            "interrupted write"
        )
        text = text[:cut]
    return text


def _read_lines(path: Path, warnings: list[str]) -> list[tuple[int, str]]:
    """Numbered lines of a text file, without a last line cut short by a crash."""
    lines = _read_text(path, warnings).split("\n")
    lines.pop()  # the text ends with a newline (or is empty)
    return [(i + 1, line.rstrip("\r")) for i, line in enumerate(lines)]


def _read_csv(
    path: Path,
    required: dict[str, type],
    warnings: list[str],
    *,
    optional: dict[str, type] | None = None,
    time_column: str = "t",
    pose_rows: bool = False,
) -> dict[str, np.ndarray]:
    """Parse one CSV file into columns; every malformed row is an error naming file and line."""
    optional = optional or {}
    text = _read_text(path, warnings)
    first = text.split("\n", 1)[0].rstrip("\r")
    if not text:
        raise SessionError(f"{path}: empty; it needs a header line ({','.join(required)})")
    header = _header(path, 1, first, required)
    types = {**{h: float for h in header}, **optional, **required}
    fast = _fast_columns(text[text.index("\n") + 1 :], header, types, required, time_column, pose_rows)
    if fast is not None:
        return fast
    lines = [(i + 1, line.rstrip("\r")) for i, line in enumerate(text.split("\n")[:-1])]
    body = [(n, line) for n, line in lines[1:] if line.strip()]
    numbers = [n for n, _ in body]
    if any('"' in line for _, line in body):
        rows = [next(csv.reader([line])) for _, line in body]
    else:
        rows = [line.split(",") for _, line in body]
    width = len(header)
    for (lineno, _), row in zip(body, rows, strict=True):
        if len(row) != width:
            raise SessionError(f"{path}: line {lineno}: {len(row)} fields where the header has {width}")
    columns = list(zip(*rows, strict=True)) if rows else [() for _ in header]
    out: dict[str, np.ndarray] = {}
    status = None
    if pose_rows:
        status = np.array([s.strip() for s in columns[header.index("status")]], dtype="<U8")
        bad = ~np.isin(status, POSE_STATUSES)
        if bad.any():
            i = int(np.argmax(bad))
            raise SessionError(
                f"{path}: line {numbers[i]}: status {str(status[i])!r} is not one of ok, missing, rejected"
            )
    for name, col in zip(header, columns, strict=True):
        kind = types[name]
        if kind is str:
            out[name] = status if (pose_rows and name == "status") else np.array(col, dtype=str)
            continue
        may_be_empty = name not in required or (pose_rows and name in ("x", "y", "theta"))
        out[name] = _convert(path, name, col, numbers, kind, may_be_empty)
    if pose_rows and status is not None:
        _check_pose_values(path, out, status == "ok", numbers)
    _check_time_order(path, out[time_column], numbers)
    return out


def _fast_columns(
    body: str,
    header: list[str],
    types: dict[str, type],
    required: dict[str, type],
    time_column: str,
    pose_rows: bool,
) -> dict[str, np.ndarray] | None:
    """The columns parsed by numpy's C reader when the file is plainly well formed, else None.

    Ten times faster than the row-by-row parse (an hour of poses in 30 ms, not
    0.3 s). Anything unusual -- quotes, blank lines, spaces, an empty cell
    where the format forbids one, a bad status, a non-finite number, time
    going backwards -- returns None, and the row-by-row parse finds and names
    the problem exactly as it always did.
    """
    if not body or any(c in body for c in ('"', " ", "\r", "\t")) or "\n\n" in body:
        return None
    text = body[:-1]  # the final newline
    # Empty cells (x, y, theta of a missing pose) become NaN; whether one may be empty is checked below.
    while ",," in text:
        text = text.replace(",,", ",nan,")
    text = text.replace(",\n", ",nan\n")
    if text.endswith(","):
        text += "nan"
    dtype = np.dtype(
        [(f"c{i}", {int: np.int64, float: np.float64, str: "U16"}[types[h]]) for i, h in enumerate(header)]
    )
    try:
        table = np.loadtxt(text.split("\n"), delimiter=",", dtype=dtype, ndmin=1, comments=None)
    except (ValueError, OverflowError):
        return None
    out = {h: table[f"c{i}"] for i, h in enumerate(header)}
    for name, kind in types.items():
        if kind is float and name in out:
            col = out[name]
            may_be_empty = name not in required or (pose_rows and name in ("x", "y", "theta"))
            finite = np.isfinite(col)
            if not finite.all() and not (may_be_empty and np.isnan(col[~finite]).all()):
                return None
    if pose_rows:
        status = out["status"].astype("<U8")
        if not np.isin(status, POSE_STATUSES).all():
            return None
        ok = status == "ok"
        for name in ("x", "y", "theta"):
            if not np.isfinite(out[name][ok]).all():
                return None
            out[name][~ok] = np.nan
        out["status"] = status
    t = out[time_column]
    if t.size > 1 and np.any(np.diff(t) < 0):
        return None
    return {h: np.ascontiguousarray(v) for h, v in out.items()}


def _header(path: Path, lineno: int, line: str, required: dict[str, type]) -> list[str]:
    header = [h.strip() for h in next(csv.reader([line]))]
    missing = [c for c in required if c not in header]
    if missing:
        raise SessionError(
            f"{path}: line {lineno}: header lacks column(s) {', '.join(missing)} "
            f"(expected {','.join(required)})"
        )
    if len(set(header)) != len(header):
        raise SessionError(f"{path}: line {lineno}: a column name appears twice in the header")
    return header


def _check_pose_values(path: Path, out: dict[str, np.ndarray], ok: np.ndarray, numbers: list[int]) -> None:
    """An ok pose has finite x, y, theta; the others are NaN whatever the file held."""
    for name in ("x", "y", "theta"):
        values = out[name]
        bad = ok & ~np.isfinite(values)
        if bad.any():
            i = int(np.argmax(bad))
            raise SessionError(f"{path}: line {numbers[i]}: an 'ok' pose needs a finite {name}")
        values[~ok] = np.nan


def _check_time_order(path: Path, t: np.ndarray, numbers: list[int]) -> None:
    if t.size > 1:
        back = np.diff(t) < 0
        if back.any():
            i = int(np.argmax(back)) + 1
            raise SessionError(
                f"{path}: line {numbers[i]}: time goes backwards ({t[i - 1]:g} s, then {t[i]:g} s); "
                "rows must be in time order"
            )


def _convert(
    path: Path, name: str, col: Iterable[str], numbers: list[int], kind: type, may_be_empty: bool
) -> np.ndarray:
    """One column to numbers; empty cells become NaN only where the format allows them."""
    values = [c.strip() for c in col]
    empty = np.array([v == "" for v in values], dtype=bool)
    if may_be_empty and empty.any():
        values = [v if v else "nan" for v in values]
    try:
        if kind is int:
            arr = np.array(values, dtype=np.int64) if values else np.empty(0, dtype=np.int64)
        else:
            arr = np.array(values, dtype=float) if values else np.empty(0)
    except (ValueError, OverflowError):
        for lineno, v in zip(numbers, values, strict=True):
            try:
                int(v) if kind is int else float(v)
            except (ValueError, OverflowError):
                what = "an integer count" if kind is int else "a number"
                raise SessionError(f"{path}: line {lineno}: {name} {v!r} is not {what}") from None
        raise SessionError(f"{path}: column {name} cannot be read") from None
    if kind is float:
        bad = ~np.isfinite(arr) & ~(empty if may_be_empty else np.zeros_like(empty))
        if bad.any():
            i = int(np.argmax(bad))
            raise SessionError(
                f"{path}: line {numbers[i]}: {name} is {str(values[i])!r}, not a finite number"
            )
    return arr
