"""OptiTrack Motive CSV exports: one rigid body's poses, levelled into the floor plane.

A Motive export (Format Version 1.2x) begins with a multi-line header:

    Format Version,1.23,Take Name,...,Capture Frame Rate,120.000000,...,Rotation Type,Quaternion,
        Length Units,Millimeters,Coordinate Space,Global
    (blank)
    ,Type,Rigid Body,Rigid Body,...,Rigid Body Marker,...,Marker,...
    ,Name,robot,robot,...,robot:Marker1,...
    ,ID,1,1,...
    ,,Rotation,Rotation,Rotation,Rotation,Position,Position,Position,Mean Marker Error,...
    Frame,Time (Seconds),X,Y,Z,W,X,Y,Z,,...

then one row per frame; a frame in which the body was lost has empty cells. The first line gives
the units (Meters, Centimeters, Millimeters), the rotation type -- Quaternion (X, Y, Z, W) or
Euler angles in degrees in one of the orders XYZ, XZY, YXZ, YZX, ZXY, ZYX (applied in the order
written, each about the axis the previous ones moved: R = R_first R_second R_third) -- and the
coordinate space (Global is the volume's frame; Local, relative to a parent, is refused).
Motive's frame is y up by default and rarely level; the floor frame is found from the data
(`floor_frame.level`), as for any 3-D pose stream.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from labtool.errors import BadInput
from labtool.files.reading import open_regular
from labtool.files.text import printable
from labtool.importers.csv_columns import HEAD, read_columns
from labtool.importers.floor_frame import level
from labtool.importers.recording import NS, PoseSeries

LENGTH_UNITS = {"meters": 1.0, "centimeters": 0.01, "millimeters": 0.001}
EULER_ORDERS = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")
HEADER_ROWS = 12  # a Motive header is 7 lines; a few more are looked at


def is_motive(path: Path) -> bool:
    """Whether the file begins as a Motive export does."""
    try:
        with open_regular(path, limit=1 << 40, what="text file") as fh:
            first = fh.read(64)
    except BadInput:
        return False
    return first.lstrip(b"\xef\xbb\xbf").startswith(b"Format Version")


@dataclass(frozen=True)
class TakeHeader:
    info: dict[str, str]  # the first line's key, value pairs
    bodies: tuple[str, ...]  # rigid bodies, in the order of their columns
    columns: dict[str, dict[str, int]]  # body -> "rot_X" / "pos_Y" ... -> column index
    axes_line: int  # 1-based line of the `Frame,Time (Seconds),...` row: data follow it


def _split(line: str) -> list[str]:
    return [c.strip().strip('"') for c in line.rstrip("\r\n").split(",")]


def read_header(path: Path) -> TakeHeader:
    with open_regular(path, limit=1 << 40, what="Motive export") as fh:
        head = fh.read(HEAD).decode("utf-8", errors="replace").removeprefix("\ufeff")
    lines = head.splitlines()[:HEADER_ROWS]
    if not lines or not lines[0].startswith("Format Version"):
        raise BadInput(
            f"{path}: not a Motive CSV export (its first line does not begin with 'Format Version')"
        )
    first = _split(lines[0])
    info = {first[i]: first[i + 1] for i in range(0, len(first) - 1, 2) if first[i]}
    rows = [_split(ln) for ln in lines]

    def row(label: str) -> list[str] | None:
        return next((r for r in rows[1:] if label in r[:2]), None)

    axes_at = next((i for i, r in enumerate(rows) if r and r[0] == "Frame"), None)
    types, names = row("Type"), row("Name")
    if axes_at is None or types is None or names is None or axes_at < 2:
        raise BadInput(
            f"{path}: the Motive header has no Type, Name and Frame rows; export with the header "
            "information on (Motive: Export Tracking Data, CSV, Header information)"
        )
    kinds, axes = rows[axes_at - 1], rows[axes_at]
    columns: dict[str, dict[str, int]] = {}
    for j in range(2, len(axes)):
        if j >= len(types) or types[j] != "Rigid Body" or j >= len(names) or j >= len(kinds):
            continue
        kind = {"Rotation": "rot", "Position": "pos"}.get(kinds[j])
        if kind is not None and axes[j] in ("X", "Y", "Z", "W"):
            columns.setdefault(names[j], {})[f"{kind}_{axes[j]}"] = j
    return TakeHeader(info, tuple(columns), columns, axes_at + 1)


def _rotation_type(path: Path, info: dict[str, str]) -> str:
    kind = info.get("Rotation Type", "Quaternion")
    if kind.lower() == "quaternion":
        return "Quaternion"
    if kind.upper() in EULER_ORDERS:
        return kind.upper()
    raise BadInput(
        f"{path}: Rotation Type {printable(kind)!r} is neither Quaternion nor an Euler order "
        f"({', '.join(EULER_ORDERS)}); export again with quaternions"
    )


def _length_scale(path: Path, info: dict[str, str]) -> float:
    unit = info.get("Length Units", "Meters")
    scale = LENGTH_UNITS.get(unit.strip().lower())
    if scale is None:
        raise BadInput(
            f"{path}: Length Units {printable(unit)!r}: labtool reads Meters, Centimeters or Millimeters; "
            "export again in one of them"
        )
    return scale


def euler_quaternions(order: str, degrees: dict[str, np.ndarray]) -> np.ndarray:
    """(n, 4) x, y, z, w of Euler angles (degrees per axis) applied in `order`, each about the moved axes."""
    n = next(iter(degrees.values())).size
    q = np.zeros((n, 4))
    q[:, 3] = 1.0
    for axis in order:
        half = np.radians(degrees[axis]) / 2.0
        e = np.zeros((n, 4))
        e[:, "XYZ".index(axis)] = np.sin(half)
        e[:, 3] = np.cos(half)
        q = _multiply(q, e)
    return q


def _multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ax, ay, az, aw = a.T
    bx, by, bz, bw = b.T
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=1,
    )


def read_take(
    path: Path, rigid_body: str | None, up: str | None = None
) -> tuple[PoseSeries, np.ndarray, dict[str, Any]]:
    """The rigid body's planar poses (stamps in ns of the take's clock), their file lines, and notes."""
    header = read_header(path)
    info = header.info
    if info.get("Coordinate Space", "Global").lower() != "global":
        raise BadInput(
            f"{path}: Coordinate Space {printable(info['Coordinate Space'])!r}: export in Global coordinates "
            "(Local ones are relative to a parent, not the room)"
        )
    rotation = _rotation_type(path, info)
    scale = _length_scale(path, info)
    if not header.bodies:
        raise BadInput(f"{path}: the take holds no rigid body; export with Rigid Bodies on")
    if rigid_body is None:
        if len(header.bodies) > 1:
            raise BadInput(
                f"{path}: the take holds the rigid bodies {', '.join(printable(b) for b in header.bodies)}; "
                "say which is the robot with --rigid-body NAME"
            )
        rigid_body = header.bodies[0]
    if rigid_body not in header.columns:
        raise BadInput(
            f"{path}: no rigid body {printable(rigid_body)!r} in the take (it holds: "
            f"{', '.join(printable(b) for b in header.bodies)})"
        )
    cols = header.columns[rigid_body]
    rot_axes = ("X", "Y", "Z", "W") if rotation == "Quaternion" else ("X", "Y", "Z")
    wanted = [f"pos_{a}" for a in "XYZ"] + [f"rot_{a}" for a in rot_axes]
    lacking = [w for w in wanted if w not in cols]
    if lacking:
        raise BadInput(
            f"{path}: rigid body {printable(rigid_body)!r} has no {', '.join(lacking)} columns for Rotation "
            f"Type {rotation}; export its position and rotation"
        )
    table = read_columns(
        path, ["1", *(str(cols[w]) for w in wanted)], option="--poses", start_line=header.axes_line
    )
    v = table.values
    t = v[:, 0]
    positions = v[:, 1:4] * scale
    if rotation == "Quaternion":
        quaternions = v[:, 4:8]
    else:
        quaternions = euler_quaternions(rotation, {a: v[:, 4 + i] for i, a in enumerate("XYZ")})
    del v
    levelled = level(t, positions, quaternions, up, name=f"{path.name} rigid body {rigid_body}")
    finite = np.all(np.isfinite(positions), axis=1) & np.all(np.isfinite(quaternions), axis=1)
    status = np.where(levelled.ok, "ok", np.where(finite, "rejected", "missing")).astype("<U8")
    t_ns = np.round(t * NS).astype(np.int64)
    poses = PoseSeries(t_ns, levelled.x, levelled.y, levelled.theta, status)
    notes = {
        "format": "motive",
        "format_version": info.get("Format Version", ""),
        "take": info.get("Take Name", ""),
        "capture_start": info.get("Capture Start Time", ""),
        "frame_rate": _number(info.get("Export Frame Rate") or info.get("Capture Frame Rate")),
        "rigid_body": rigid_body,
        "rotation_type": rotation,
        "length_units": info.get("Length Units", "Meters"),
        "frames": int(t.size),
        "frames_lost": int(np.count_nonzero(~finite)),
        "floor_frame": levelled.as_source(),
    }
    return poses, table.lines, notes


def _number(text: str | None) -> float | None:
    try:
        value = float(text) if text is not None else math.nan
    except ValueError:
        return None
    return value if math.isfinite(value) else None
