"""Wheels, poses and a gyro from text files (CSV, tab or space separated, tagged logs, Motive exports).

The user names where each stream is (`--wheels FILE[@TAG]:TIME,LEFT,RIGHT`, `--poses
FILE[@TAG]:TIME,X,Y[,YAW]` or `--poses TAKE.csv` for a Motive export, `--imu
FILE[@TAG]:TIME,YAW_RATE[,YAW]`) and its units; this module turns the numbers into labtool's
`Recording` -- integer counts, planar poses and the gyro on one clock, in SI units -- and
`recording.write_session` writes the folder, as for a ROS bag (docs/import.md). Poses without a
YAW column are positions only; the gyro goes through the checks every importer's does
(`labtool.importers.gyro`), with or without poses.

Wheels: counts (or angles with `wheel_unit`), cumulative or, with `increments`, counts since the
previous row (summed here). Several wheels per side (`a+b`) are averaged: the mean of k encoders
of N counts per revolution is their sum at k*N counts per revolution, so integer counts stay
exact. Poses: x, y in `length_unit`, the heading in `yaw_unit`, wrapped or not (unwrapped here);
an empty cell is a lost pose (`missing`). Time must not go back within a file; rows that repeat
a stamp keep one reading (the last wheel reading, which holds every count; the first pose) and
are counted in the manifest.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from labtool.errors import BadInput
from labtool.files.text import printable
from labtool.importers.csv_columns import Columns, ColumnSpec, read_columns
from labtool.importers.gyro import gyro_series, rate_from_yaw, without_poses
from labtool.importers.motive import is_motive, read_take
from labtool.importers.recording import (
    NS,
    ImportResult,
    ImuSeries,
    PhaseRequest,
    PoseSeries,
    Recording,
    RobotDescription,
    WheelSeries,
    averaged_wheels,
    counts_from_angles,
    write_session,
)
from labtool.importers.summed_counts import summed_counts

TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}
LENGTH_UNITS = {"m": 1.0, "cm": 1e-2, "mm": 1e-3}
YAW_UNITS = {"rad": 1.0, "deg": math.pi / 180.0}
WHEEL_UNITS = {"ticks": None, "rad": 1.0, "deg": math.pi / 180.0, "rev": 2.0 * math.pi}
IMU_UNITS = {"rad": 1.0, "deg": math.pi / 180.0}  # the gyro's angle: YAW_RATE per second, YAW
WHEEL_ROLES = ("TIME", "LEFT", "RIGHT")
POSE_ROLES = ("TIME", "X", "Y", "YAW")  # YAW may be left out: positions only
IMU_ROLES = ("TIME", "YAW_RATE", "YAW")  # YAW may be left out
IMU_YAW_ROLES = ("TIME", "YAW")  # an IMU log with a heading and no rate
# When the wheels and the poses do not overlap: what this importer's options offer.
CLOCK_HINT = (
    "record both at once, or, for files stamped by two clocks, measure the offset and give --pose-offset S "
    "(seconds added to the pose times)"
)


@dataclass(frozen=True)
class CsvSelection:
    """Which columns of which files hold the wheels and the poses, and in which units."""

    wheels: ColumnSpec
    poses: ColumnSpec | None  # None: no poses, the gyro (`imu`) is the reference
    rigid_body: str | None = None  # a Motive export's rigid body (None: its only one)
    increments: bool = False  # the wheel columns hold counts since the previous row
    time_unit: str = "s"
    length_unit: str = "m"
    yaw_unit: str = "rad"
    wheel_unit: str = "ticks"
    pose_offset: float = 0.0  # s added to the pose stamps, to put them on the wheels' clock
    up: str | None = None  # a Motive frame's height axis, when the data cannot tell
    imu: ColumnSpec | None = None  # the robot's gyro: TIME,YAW_RATE[,YAW] or (`imu_yaw_only`) TIME,YAW
    imu_yaw_only: bool = False  # the IMU log has a yaw and no rate: the rate is its difference
    imu_unit: str = "rad"  # the gyro's angle unit: YAW_RATE in it per second, YAW in it

    def specs(self) -> list[ColumnSpec]:
        """The streams named, wheels first."""
        return [s for s in (self.wheels, self.poses, self.imu) if s is not None]


def _choice(value: str, choices: dict[str, Any], option: str) -> Any:
    if value not in choices:
        raise BadInput(f"{option} {printable(value)!r}: choose {', '.join(choices)}")
    return choices[value]


def _stamps(spec: ColumnSpec, lines: np.ndarray, name: str, t: np.ndarray, scale: float) -> np.ndarray:
    """Integer ns of a time column; a non-finite stamp or one that goes back is a BadInput naming its line."""
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        raise BadInput(
            f"{spec.option}: {spec.path}: line {lines[bad[0]]} has no time ({printable(name)} is empty "
            "or not finite); every row needs its time"
        )
    back = np.flatnonzero(np.diff(t) < 0)
    if back.size:
        i = back[0]
        raise BadInput(
            f"{spec.option}: {spec.path}: time goes back at line {lines[i + 1]} ({t[i + 1]:g} after "
            f"{t[i]:g} on line {lines[i]}); the rows must be in time order (two logs in one file?)"
        )
    origin = float(t[0])
    return np.round((t - origin) * (scale * NS)).astype(np.int64) + round(origin * scale * NS)


def _unique(t_ns: np.ndarray, keep: str) -> np.ndarray:
    """Indices of one row per stamp (the first or the last of rows sharing it), in time order."""
    if t_ns.size == 0:
        return np.zeros(0, dtype=np.int64)
    if keep == "first":
        return np.flatnonzero(np.concatenate(([True], np.diff(t_ns) != 0)))
    return np.flatnonzero(np.concatenate((np.diff(t_ns) != 0, [True])))


class _Files:
    """Reads each (file, tag) once, with the columns of every stream that names it."""

    def __init__(self, sel: CsvSelection) -> None:
        self.wanted: dict[tuple[Path, str | None], list[str]] = {}
        for spec in sel.specs():
            if spec.roles:
                cols = self.wanted.setdefault((spec.path, spec.tag), [])
                cols.extend(c for role in spec.roles for c in role if c not in cols)
        self.tables: dict[tuple[Path, str | None], Columns] = {}

    def columns(self, spec: ColumnSpec) -> tuple[Columns, list[list[int]]]:
        key = (spec.path, spec.tag)
        if key not in self.tables:
            self.tables[key] = read_columns(spec.path, self.wanted[key], option=spec.option, tag=spec.tag)
        where = self.wanted[key]
        return self.tables[key], [[where.index(c) for c in role] for role in spec.roles]


def _check_file(spec: ColumnSpec) -> None:
    if not spec.path.exists():
        raise BadInput(f"{spec.option} {printable(spec.text)}: no such file {spec.path}")


def _wheels(
    sel: CsvSelection, files: _Files, known_ticks: int | None
) -> tuple[WheelSeries, int, dict[str, Any]]:
    spec = sel.wheels
    if not spec.roles:
        raise BadInput(
            f"--wheels {printable(spec.text)}: name the columns, e.g. --wheels {spec.path}:TIME,LEFT,RIGHT "
            "(header names or 0-based indices; LEFT may be a+b for two wheels)"
        )
    table, (t_col, l_cols, r_cols) = files.columns(spec)
    v = table.values
    t = v[:, t_col[0]]
    sides = [v[:, l_cols], v[:, r_cols]]
    empty = ~np.all(np.isfinite(np.hstack(sides)), axis=1)
    notes: dict[str, Any] = {
        "file": spec.path.name,
        "tag": spec.tag,
        "columns": {
            "time": table.names[t_col[0]],
            "left": [table.names[i] for i in l_cols],
            "right": [table.names[i] for i in r_cols],
        },
        "delimiter": table.delimiter,
        "time_unit": sel.time_unit,
        "increments": sel.increments,
    }
    if empty.any():
        first = int(table.lines[np.flatnonzero(empty)[0]])
        if sel.increments:
            raise BadInput(
                f"--wheels: {spec.path}: line {first} has an empty or non-finite wheel cell; with "
                "--increments every row's counts are needed (a lost row loses its counts)"
            )
        notes["rows_without_counts"] = int(empty.sum())
    keep = ~empty
    lines = table.lines[keep]
    t_ns = _stamps(spec, lines, table.names[t_col[0]], t[keep], TIME_UNITS[sel.time_unit])
    left, right = (s[keep] for s in sides)
    angle_scale = _choice(sel.wheel_unit, WHEEL_UNITS, "--wheel-unit")
    nl, nr = left.shape[1], right.shape[1]
    k = math.lcm(nl, nr)
    fine = None  # the counts per revolution wheel angles are whole steps of, if known
    if angle_scale is None:  # counts
        for side, cols in ((left, l_cols), (right, r_cols)):
            frac = np.flatnonzero(side != np.round(side))
            if frac.size:
                i = frac[0]
                j = int(np.flatnonzero(side[i] != np.round(side[i]))[0])
                raise BadInput(
                    f"--wheels: {spec.path}: line {lines[i]}, {table.names[cols[j]]}: {side[i, j]:g} is "
                    "not a whole number of encoder counts; for wheel angles give --wheel-unit rad|deg|rev"
                )
        if sel.increments:
            left, right = np.cumsum(left, axis=0), np.cumsum(right, axis=0)
        counts_l, counts_r = summed_counts(left.T, k), summed_counts(right.T, k)  # whole counts (checked)
        base = known_ticks
        if not base:
            raise BadInput(
                "--wheels holds encoder counts: give --ticks-per-rev N (counts per wheel revolution) or a "
                "--profile that has it"
            )
        ticks = base * k
        if k > 1:
            notes["counts"] = (
                f"the mean of {nl} left and {nr} right wheels: their counts summed (x{k // nl} left, "
                f"x{k // nr} right) at {base} x {k} = {ticks} counts per revolution"
            )
    else:
        if sel.increments:
            left, right = np.cumsum(left, axis=0), np.cumsum(right, axis=0)
        ang_l, ang_r = left.mean(axis=1) * angle_scale, right.mean(axis=1) * angle_scale
        # The mean of k angles in whole steps of an N-count encoder is a whole step of k N counts.
        fine = known_ticks * k if known_ticks else None
        counts_l, counts_r, ticks, note = counts_from_angles(ang_l, ang_r, fine)
        notes["wheel_unit"] = sel.wheel_unit
        notes["counts"] = note
    # Whole counts (or angles in whole steps) of each wheel are summed; other angles rounded once.
    notes |= averaged_wheels(nl, nr, summed=angle_scale is None or ticks == fine)
    one = _unique(t_ns, "last")
    if one.size < t_ns.size:
        notes["duplicate_stamps"] = int(t_ns.size - one.size)
    return WheelSeries(t_ns[one], counts_l[one], counts_r[one]), ticks, notes


def _plain_poses(spec: ColumnSpec, sel: CsvSelection, files: _Files) -> tuple[PoseSeries, dict[str, Any]]:
    """Poses from columns; without a YAW column, positions only (theta NaN in every ok pose: a
    positions-only source, `recording.write_session`)."""
    table, cols = files.columns(spec)
    t_col, x_col, y_col = cols[:3]
    yaw_col = cols[3] if len(cols) > 3 else None
    v = table.values
    t = v[:, t_col[0]]
    length = _choice(sel.length_unit, LENGTH_UNITS, "--length-unit")
    yaw_scale = _choice(sel.yaw_unit, YAW_UNITS, "--yaw-unit")
    x, y = v[:, x_col[0]] * length, v[:, y_col[0]] * length
    t_ns = _stamps(spec, table.lines, table.names[t_col[0]], t, TIME_UNITS[sel.time_unit])
    ok = np.isfinite(x) & np.isfinite(y)
    nan = np.full(t.size, np.nan)
    theta = nan.copy()
    if yaw_col is not None:
        theta = v[:, yaw_col[0]] * yaw_scale
        ok &= np.isfinite(theta)
        theta[ok] = np.unwrap(theta[ok])
    status = np.where(ok, "ok", "missing").astype("<U8")
    poses = PoseSeries(t_ns, np.where(ok, x, nan), np.where(ok, y, nan), np.where(ok, theta, nan), status)
    notes = {
        "file": spec.path.name,
        "tag": spec.tag,
        "format": "columns",
        "columns": {
            "time": table.names[t_col[0]],
            "x": table.names[x_col[0]],
            "y": table.names[y_col[0]],
            "yaw": table.names[yaw_col[0]] if yaw_col is not None else None,
        },
        "delimiter": table.delimiter,
        "time_unit": sel.time_unit,
        "length_unit": sel.length_unit,
        "poses_missing": int(np.count_nonzero(~ok)),
    }
    if yaw_col is not None:
        notes["yaw_unit"] = sel.yaw_unit
    else:
        notes["heading"] = "none: positions only (no YAW column)"
    return poses, notes


def _imu(spec: ColumnSpec, sel: CsvSelection, files: _Files) -> tuple[ImuSeries, dict[str, Any]]:
    """The gyro's rate (and yaw) from columns, in rad/s and rad, checked as every importer's gyro is
    (`labtool.importers.gyro`); a yaw alone gives its rate by central differences."""
    if not spec.roles:
        columns = "TIME,YAW" if sel.imu_yaw_only else "TIME,YAW_RATE[,YAW]"
        raise BadInput(
            f"{spec.option} {printable(spec.text)}: name the columns, e.g. "
            f"{spec.option} {spec.path}:{columns}"
        )
    table, cols = files.columns(spec)
    v = table.values
    t_ns = _stamps(spec, table.lines, table.names[cols[0][0]], v[:, cols[0][0]], TIME_UNITS[sel.time_unit])
    scale = _choice(sel.imu_unit, IMU_UNITS, "--imu-unit")
    names = {"time": table.names[cols[0][0]]}
    duplicates = None  # repeated stamps are gyro_series' to drop and count, but for a yaw's differences
    if sel.imu_yaw_only:
        yaw = v[:, cols[1][0]] * scale
        # The central difference needs one yaw a stamp: the first finite one, the rest counted here.
        order = np.lexsort((~np.isfinite(yaw), t_ns))
        t_ns, yaw = t_ns[order], yaw[order]
        one = _unique(t_ns, "first")
        duplicates = int(t_ns.size - one.size)
        t_ns, yaw = t_ns[one], yaw[one]
        rate = rate_from_yaw(t_ns, yaw)
        names["yaw"] = table.names[cols[1][0]]
        how = "the central difference of the unwrapped yaw (the log has no rate)"
    else:
        rate = v[:, cols[1][0]] * scale
        yaw = v[:, cols[2][0]] * scale if len(cols) > 2 else None
        names["yaw_rate"] = table.names[cols[1][0]]
        if yaw is not None:
            names["yaw"] = table.names[cols[2][0]]
        how = "the log's rate column"
    hint = f"give --imu-unit deg for a log in degrees (now {sel.imu_unit})"
    series, notes = gyro_series(t_ns, rate, yaw, f"{spec.option} {spec.path}", hint)
    if duplicates is not None:
        notes["duplicate_stamps_dropped"] = duplicates
    return series, {
        "file": spec.path.name,
        "tag": spec.tag,
        "columns": names,
        "unit": sel.imu_unit,
        "rate": how,
        **notes,
        "yaw": "the log's yaw column" if series.yaw is not None else "none",
    }


def _poses(spec: ColumnSpec, sel: CsvSelection, files: _Files) -> tuple[PoseSeries, dict[str, Any]]:
    """The pose stream: a Motive export's rigid body or plain columns, one pose a stamp, offset."""
    motive = not spec.roles and is_motive(spec.path)
    if sel.rigid_body is not None and not motive:
        raise BadInput(
            f"--rigid-body is for a Motive export, and {spec.path} is not one (its first line does not "
            "begin with 'Format Version'); name its columns: --poses FILE:TIME,X,Y,YAW"
        )
    if motive:
        if sel.length_unit != "m" or sel.yaw_unit != "rad":
            raise BadInput(
                f"--length-unit and --yaw-unit are for plain columns; {spec.path} is a Motive export, "
                "whose header gives its units"
            )
        poses, _, pose_notes = read_take(spec.path, sel.rigid_body, sel.up)
        pose_notes = {"file": spec.path.name, **pose_notes}
    elif not spec.roles:
        raise BadInput(
            f"--poses {printable(spec.text)}: name the columns, e.g. --poses "
            f"{spec.path}:TIME,X,Y,YAW (or TIME,X,Y for positions only), or give a Motive export (its "
            "first line begins with 'Format Version')"
        )
    else:
        if sel.up is not None:
            raise BadInput("--up is for a Motive export's 3-D poses; plain columns are planar already")
        poses, pose_notes = _plain_poses(spec, sel, files)
    first = _unique(poses.t_ns, "first")
    if first.size < len(poses):
        pose_notes["duplicate_stamps"] = int(len(poses) - first.size)
        poses = PoseSeries(*(a[first] for a in (poses.t_ns, poses.x, poses.y, poses.theta, poses.status)))
    if sel.pose_offset:
        poses = PoseSeries(
            poses.t_ns + round(sel.pose_offset * NS), poses.x, poses.y, poses.theta, poses.status
        )
        pose_notes["offset_s"] = sel.pose_offset
    return poses, pose_notes


def read_csv(sel: CsvSelection, known_ticks: int | None = None) -> Recording:
    """The wheels, the poses and the gyro the selection names, as a `Recording`."""
    if sel.poses is None and sel.imu is None:
        raise BadInput(
            "give the reference: --poses FILE:TIME,X,Y[,YAW] (or a Motive export), or the robot's gyro "
            "with --imu FILE:TIME,YAW_RATE[,YAW] or --imu-yaw FILE:TIME,YAW"
        )
    for spec in sel.specs():
        _check_file(spec)
    for value, table, option in (
        (sel.time_unit, TIME_UNITS, "--time-unit"),
        (sel.length_unit, LENGTH_UNITS, "--length-unit"),
        (sel.yaw_unit, YAW_UNITS, "--yaw-unit"),
        (sel.wheel_unit, WHEEL_UNITS, "--wheel-unit"),
        (sel.imu_unit, IMU_UNITS, "--imu-unit"),
    ):
        _choice(value, table, option)
    if not math.isfinite(sel.pose_offset):
        raise BadInput("--pose-offset must be a finite number of seconds")
    if sel.poses is None and (sel.rigid_body is not None or sel.up is not None or sel.pose_offset):
        raise BadInput("--rigid-body, --up and --pose-offset are for --poses, and none is given")
    files = _Files(sel)
    poses, pose_notes = _poses(sel.poses, sel, files) if sel.poses is not None else (None, None)
    imu, imu_notes = _imu(sel.imu, sel, files) if sel.imu is not None else (None, None)
    wheels, ticks, wheel_notes = _wheels(sel, files, known_ticks)
    wheel_source = f"{sel.wheels.path.name} (wheels)"
    if poses is not None:
        notes = {"kind": "csv", "wheels": wheel_notes, "poses": pose_notes}
        rec = Recording(wheels, poses, ticks, wheel_source, f"{sel.poses.path.name} (poses)", notes, imu)
    elif imu is not None and sel.imu is not None:  # the gyro is the reference (docs/onboard.md)
        notes = {"kind": "csv", "wheels": wheel_notes}
        rec = without_poses(wheels, ticks, notes, wheel_source, imu, f"{sel.imu.path.name} (gyro)")
    else:  # the first check above asked for one of them
        raise BadInput("give the reference: --poses or --imu")
    if imu_notes is not None:
        rec.notes["imu"] = imu_notes
    return rec


def import_csv(
    sel: CsvSelection,
    out: Path,
    robot: RobotDescription,
    request: PhaseRequest,
    pose_kind: str = "camera",
    distances: tuple[Any, ...] = (),
) -> ImportResult:
    """Read the files and write the session folder `out` (which must not exist): `pose_kind` is what
    made the poses (`--pose-source`), `distances` the tape-measured runs (`--distance`)."""
    rec = read_csv(sel, robot.ticks_per_rev)
    return write_session(
        Path(out), rec, robot, request, {}, pose_kind=pose_kind, distances=distances, clock_hint=CLOCK_HINT
    )
