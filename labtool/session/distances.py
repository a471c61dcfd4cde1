"""Tape-measured straight runs: `distances` in session.json and `--distance T0,T1,METRES[,STD]`.

A gyro gives the heading but no length; one run the operator measured with a tape gives the
scale (docs/onboard.md). The same record is read from the manifest (by the session reader) and
from the command line (`import`, `estimate`, `session add-distance`, the app), and checked alike,
each problem in one sentence. Against the wheels a run is checked here too, once for every
caller: inside their data, at rest at both ends (the tape's marks were made there), moving between.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from labtool.errors import BadInput, SessionError
from labtool.kinematics.params import Params
from labtool.session.data import Distance
from labtool.session.format import is_number

# A tape measure read to the millimetre over a metre or two, its ends marked on the floor by eye.
DEFAULT_STD = 0.001  # m
MAX_METRES = 1000.0
REST_WINDOW = 0.25  # s either side of a run's ends in which the wheels must be still
REST_TRAVEL = 0.0005  # m of travel (nominal radius) that still counts as still
RUN_STDS = 10.0  # a run rolls at least this many of its tape's stds: a shorter one is not what was measured
# s before the wheels first turn (after they last turn) at which a recorded run's ends are stamped:
# twice the rest window, so that a reading late by a robot period still finds the wheels still.
MARK = 2.0 * REST_WINDOW
# How far a measured length may be from what the wheels rolled by the nominal radii: nominal values
# are never 50 % off (labtool's own rule for --params), millimetres typed as metres are 1000x.
MAX_OFF = 0.5
_FORM = "T0,T1,METRES[,STD] (session seconds, metres), e.g. 2.0,19.5,1.000,0.001"


def _checked(t0: float, t1: float, metres: float, std: float, where: str, error: type[BadInput]) -> None:
    if not t0 < t1:
        raise error(f"{where}: t0 ({t0:g} s) must be before t1 ({t1:g} s)")
    if not 0 < metres <= MAX_METRES:
        raise error(
            f"{where}: the length {metres:g} must be a positive number of metres, at most {MAX_METRES:g}"
        )
    if not 0 < std < metres:
        raise error(
            f"{where}: the std {std:g} must be a positive number of metres, smaller than the length "
            f"(a tape read to the millimetre: {DEFAULT_STD:g})"
        )


def checked(d: Distance, where: str) -> Distance:
    """`d` if its times, length and std are possible (what the app's fields give), else a BadInput."""
    _checked(d.t0, d.t1, d.metres, d.std, where, BadInput)
    return d


def parse_distance(text: str, option: str = "--distance") -> Distance:
    """`T0,T1,METRES[,STD]` from the command line, as a `Distance` of source "option"."""
    parts = [p.strip() for p in str(text).split(",")]
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(values) not in (3, 4) or not all(math.isfinite(v) for v in values):
        raise BadInput(f"{option} {text!r} is not {_FORM}")
    t0, t1, metres = values[:3]
    std = values[3] if len(values) == 4 else DEFAULT_STD
    _checked(t0, t1, metres, std, f"{option} {text}", BadInput)
    return Distance(t0, t1, metres, std, "option")


def read_distances(raw: object, where: str) -> tuple[Distance, ...]:
    """session.json's `distances`: a list of {t0, t1, metres, std?}; a SessionError names the entry."""
    if not isinstance(raw, list):
        raise SessionError(f"{where}: 'distances' must be a list of {{t0, t1, metres, std}} objects")
    out = []
    for i, entry in enumerate(raw):
        at = f"{where}: distances[{i}]"
        if not isinstance(entry, dict):
            raise SessionError(f"{at} must be an object with t0, t1 (session seconds), metres and std")
        for key in ("t0", "t1", "metres"):
            if not is_number(entry.get(key)):
                raise SessionError(f"{at}.{key} is {entry.get(key)!r:.40}; it must be a number")
        std = entry.get("std", DEFAULT_STD)
        if not is_number(std):
            raise SessionError(f"{at}.std is {std!r:.40}; it must be a number of metres")
        d = Distance(float(entry["t0"]), float(entry["t1"]), float(entry["metres"]), float(std))
        _checked(d.t0, d.t1, d.metres, d.std, at, SessionError)
        out.append(d)
    return tuple(out)


def records(distances: tuple[Distance, ...] | list[Distance]) -> list[dict[str, Any]]:
    """The manifest's `distances` for these runs."""
    return [d.record() for d in distances]


def run_line(i: int, d: Distance) -> str:
    """One run as `session add-distance` and `info` print it, named by its place in the manifest, so
    that an error naming `distances[1]` points at the line that says it."""
    return f"distances[{i}]: {d.t0:.10g} s to {d.t1:.10g} s, {d.metres:.10g} m (std {d.std:.10g} m)"


# --------------------------------------------------------------------------- a run against the wheels


def rolled(
    t: np.ndarray, right: np.ndarray, left: np.ndarray, t0: float, t1: float, nominal: Params
) -> float:
    """How far (m, nominal radii) the wheel that moved most rolled within [t0, t1]; angles in rad."""
    a, b = max(t0, t[0]), min(t1, t[-1])
    moves = []
    for angles, r in ((right, nominal.r_right), (left, nominal.r_left)):
        inside = angles[(t >= a) & (t <= b)]
        ends = np.interp([a, b], t, angles)
        moves.append(r * float(np.ptp(np.concatenate((inside, ends)))))
    return max(moves)


def rolled_between(
    t: np.ndarray, right: np.ndarray, left: np.ndarray, t0: float, t1: float, nominal: Params
) -> float:
    """The axle midpoint's travel (m, nominal radii) from t0 to t1: what a straight run measures."""
    d_right, d_left = (float(np.ptp(np.interp([t0, t1], t, angles))) for angles in (right, left))
    return 0.5 * (nominal.r_right * d_right + nominal.r_left * d_left)


def check_run(
    t: np.ndarray, right: np.ndarray, left: np.ndarray, d: Distance, nominal: Params, name: str
) -> None:
    """Refuse (BadInput, naming the run as `name`) a run the wheels cannot have driven as measured:
    outside their data, moving at either end, or rolling less than ten times the tape's std."""
    if t.size < 2 or d.t0 < t[0] or d.t1 > t[-1]:
        span = f"{t[0]:g} s to {t[-1]:g} s" if t.size else "no readings"
        raise BadInput(f"{name}: {d.t0:g} s to {d.t1:g} s lies outside the encoder data ({span})")
    for end in (d.t0, d.t1):
        moved = rolled(t, right, left, end - REST_WINDOW, end + REST_WINDOW, nominal)
        if moved > REST_TRAVEL:
            raise BadInput(
                f"{name}: the robot was moving at {end:g} s (its wheels rolled {moved * 1000:.1f} mm "
                f"within {REST_WINDOW:g} s of it); give T0 and T1 where it stood still, before and "
                "after the measured run"
            )
    travel = rolled_between(t, right, left, d.t0, d.t1, nominal)
    if travel < RUN_STDS * d.std:
        raise BadInput(
            f"{name}: the wheels rolled only {travel * 1000:.1f} mm between {d.t0:g} s and {d.t1:g} s, "
            f"not the {d.metres:g} m measured; check T0 and T1 (session seconds)"
        )
    if abs(d.metres / travel - 1.0) > MAX_OFF:  # millimetres typed as metres, or the wrong run
        raise BadInput(
            f"{name}: {d.metres:g} m is more than {MAX_OFF:.0%} off the {travel:.3f} m the wheels rolled "
            f"between {d.t0:g} s and {d.t1:g} s (nominal radii); a length is in metres (for 152 mm: "
            "0.152), and T0 and T1 are the rests around the run measured"
        )


def check_runs(
    t: np.ndarray,
    right: np.ndarray,
    left: np.ndarray,
    runs: Sequence[tuple[str, Distance]],
    nominal: Params,
) -> None:
    """`check_run` on each (name, run), and no two overlapping: a stretch between two rests is measured
    once (two runs over it would count its wheel data twice and narrow the interval by sqrt 2). The
    one check of every way a run comes in: `import --distance`, `estimate --distance`, session.json,
    `session add-distance` and the app."""
    for i, (name, d) in enumerate(runs):
        check_run(t, right, left, d, nominal, name)
        for other_name, other in runs[:i]:
            if d.t0 < other.t1 and other.t0 < d.t1:
                raise BadInput(
                    f"{name}: overlaps {other_name} ({other.t0:g} s to {other.t1:g} s, {other.metres:g} m); "
                    "each straight run between two rests is measured once"
                )


def run_stamps(
    t: np.ndarray, right: np.ndarray, left: np.ndarray, t_from: float, t_to: float, nominal: Params
) -> tuple[float, float] | None:
    """T0 and T1 of the one motion between `t_from` and `t_to` (wheel angles, rad): `MARK` s before the
    wheels first roll more than REST_TRAVEL and after they last do, or None if they never did (or
    these fall outside).

    A recorded straight run is stamped from the wheels, not from the commands: a real robot starts
    a period or two after it is told to, and a stamp must fall where the wheels stood still. Still
    is what `check_run` calls still (a rolled span of REST_TRAVEL at most, nominal radii): a count
    of encoder jitter in the rest is not the run's start (it made a stamp `check_run` refused, and
    the app skipped the taped run)."""
    inside = np.flatnonzero((t >= t_from) & (t <= t_to))
    if inside.size < 2:
        return None

    def span(order: np.ndarray) -> np.ndarray:
        """How far the wheel that moved most has rolled (ptp, m) over the readings up to each one."""
        out = np.zeros(order.size)
        for angles, r in ((right, nominal.r_right), (left, nominal.r_left)):
            a = angles[order]
            out = np.maximum(out, r * (np.maximum.accumulate(a) - np.minimum.accumulate(a)))
        return out

    ahead, behind = span(inside) > REST_TRAVEL, span(inside[::-1]) > REST_TRAVEL
    if not ahead.any():
        return None
    first = int(inside[int(np.argmax(ahead)) - 1])  # the last reading before the wheels rolled
    last = int(inside[::-1][int(np.argmax(behind)) - 1])  # the first reading once still
    t0, t1 = round(float(t[first]) - MARK, 6), round(float(t[last]) + MARK, 6)
    return (t0, t1) if t_from <= t0 and t1 <= t_to else None  # a run cut short has no rest to stamp
