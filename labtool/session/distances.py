"""Tape-measured straight runs: `distances` in session.json and `--distance T0,T1,METRES[,STD]`.

A gyro gives the heading but no length; one run the operator measured with a tape gives the
scale (docs/onboard.md). The same record is read from the manifest (by the session reader) and
from the command line (`import`, `estimate`), and checked alike, each problem in one sentence.
"""

from __future__ import annotations

import math
from typing import Any

from labtool.errors import BadInput, SessionError
from labtool.session.data import Distance

# A tape measure read to the millimetre over a metre or two, its ends marked on the floor by eye.
DEFAULT_STD = 0.001  # m
MAX_METRES = 1000.0
_FORM = "T0,T1,METRES[,STD] (session seconds, metres), e.g. 2.0,19.5,1.000,0.001"


def _number(value: object) -> bool:
    return not isinstance(value, bool) and isinstance(value, int | float) and math.isfinite(value)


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
            if not _number(entry.get(key)):
                raise SessionError(f"{at}.{key} is {entry.get(key)!r:.40}; it must be a number")
        std = entry.get("std", DEFAULT_STD)
        if not _number(std):
            raise SessionError(f"{at}.std is {std!r:.40}; it must be a number of metres")
        d = Distance(float(entry["t0"]), float(entry["t1"]), float(entry["metres"]), float(std))
        _checked(d.t0, d.t1, d.metres, d.std, at, SessionError)
        out.append(d)
    return tuple(out)


def records(distances: tuple[Distance, ...] | list[Distance]) -> list[dict[str, Any]]:
    """The manifest's `distances` for these runs."""
    return [d.record() for d in distances]
