"""What is measured after a session was recorded: a tape-measured straight run added to its manifest,
or taken out of it again.

The tape is read once the robot has stopped, so the length comes after the recording: `labtool
session add-distance` and the app's Run step both add it here, checked as the estimate will check
it (labtool/session/distances.py), so that a typo is refused now and not at the next estimate.
`labtool session remove-distance` takes a run out by its index (`distances[1]`), for the typo that
passed the checks (1.54 typed for 1.45 m). Only session.json changes, replaced atomically through
the session writer; the recorded rows are never touched, and a session still being recorded is
refused (its writer owns the manifest).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from labtool.errors import BadInput
from labtool.files.text import printable
from labtool.kinematics.odometry import wheel_angles
from labtool.session.data import Distance, Phase, SessionData
from labtool.session.distances import check_runs, read_distances, records, run_stamps
from labtool.session.format import DISTANCES, MANIFEST, TAPE_PHASE
from labtool.session.reader import effective_status, load, read_manifest
from labtool.session.writer import rewrite_manifest


def add_distances(
    folder: Path | str, distances: Sequence[Distance], names: Sequence[str] | None = None
) -> tuple[Distance, ...]:
    """Add tape-measured runs to the session in `folder`; returns every run it now holds.

    Each run is checked against the session's wheels (inside their data, at rest at both ends,
    moving between) and against the runs already there and given before it (a run between two
    rests is measured once: two overlapping runs would count one stretch of wheel data twice).
    `names` say each run in the sentences (default `T0,T1,METRES`). Nothing is written unless
    every run passes. Raises `BadInput` (a bad run, a live session), `SessionError` (an unreadable
    folder) or `WriteFailed` (a full disk, a read-only folder).
    """
    folder = Path(folder)
    _amendable(folder, "add the distance")
    data = load(folder)
    if not distances:
        return data.distances
    enc = data.encoders
    right, left = wheel_angles(enc.right, data.ticks_per_rev), wheel_angles(enc.left, data.ticks_per_rev)
    given = [(f"distances[{i}], already in the session", d) for i, d in enumerate(data.distances)]
    for i, d in enumerate(distances):
        given.append((names[i] if names is not None else f"{d.t0:g},{d.t1:g},{d.metres:g}", d))
    check_runs(enc.t, right, left, given, data.nominal)
    added = [replace(d, source="session") for d in distances]
    return _store(folder, data.manifest, [*data.distances, *added])


def remove_distances(folder: Path | str, indexes: Sequence[int | str]) -> tuple[Distance, ...]:
    """Take the runs at `indexes` (ints, or their text as typed: `1` or `distances[1]`) out of the
    session in `folder`; returns the runs it still holds, in their order (so renumbered from 0).

    Only the manifest is read: a run is taken out without the wheels' data, so a run that no longer
    fits it can still be removed. An index not of a run there (out of range, negative, not an
    integer, given twice) is one sentence naming it and the valid range, and nothing is written.
    Raises as `add_distances` does.
    """
    folder = Path(folder)
    manifest = _amendable(folder, "remove the distance")
    runs = read_distances(manifest.get(DISTANCES, []), str(folder / MANIFEST))
    chosen: list[int] = []
    for given in indexes:
        i = _index(given, len(runs), manifest["id"])
        if i in chosen:
            raise BadInput(
                f"index {printable(str(given))} names distances[{i}] again; give each run once "
                f"({_runs_there(len(runs), manifest['id'])})"
            )
        chosen.append(i)
    if not chosen:
        return runs
    return _store(folder, manifest, [d for i, d in enumerate(runs) if i not in chosen])


# A run as `info` and add-distance print it, or its number: ASCII digits, as printed, no spaces or
# signs; nine at most (no session holds a billion runs, and int() refuses 4300 digits with a traceback).
_INDEX = re.compile(r"distances\[([0-9]{1,9})\]|([0-9]{1,9})")


def _index(given: int | str, count: int, session: str) -> int:
    """The run `given` names among `count`, or a BadInput naming it and the valid range."""
    if isinstance(given, int):
        i: int | None = given
    else:
        match = _INDEX.fullmatch(str(given))
        i = int(match.group(1) or match.group(2)) if match else None
    if i is not None and 0 <= i < count:
        return i
    what = "is not a run there" if i is not None else "is not an index (a run's number, 0 or distances[0])"
    shown = printable(str(given))
    shown = shown if len(shown) <= 40 else shown[:40] + "..."
    raise BadInput(f"index {shown} {what}; {_runs_there(count, session)}")


def _runs_there(count: int, session: str) -> str:
    """The valid range of indexes, said for a sentence."""
    if count == 0:
        return f"session {session} holds no tape-measured runs to remove"
    if count == 1:
        return f"session {session} holds one run, distances[0]: give 0"
    last = count - 1
    return f"session {session} holds {count} runs, distances[0] to distances[{last}]: give 0 to {last}"


def _amendable(folder: Path, doing: str) -> dict[str, Any]:
    """The checked manifest of a session that may be amended: refused (SessionError) if `folder` is
    not a session, and (BadInput) while its writer still records it, before its rows are read (they
    are still coming); `doing` says what to do once its run has ended."""
    manifest = read_manifest(folder)
    if effective_status(folder, manifest) == "recording":
        raise BadInput(
            f"{folder}: session {manifest['id']} is still being recorded; {doing} once its run has ended"
        )
    return manifest


def _store(folder: Path, manifest: dict[str, Any], runs: list[Distance]) -> tuple[Distance, ...]:
    """session.json with `distances` replaced by `runs`, nothing else in it changed; the runs."""
    manifest = dict(manifest)
    manifest[DISTANCES] = records(runs)
    rewrite_manifest(folder, manifest)
    return tuple(runs)


def recorded_runs(data: SessionData) -> list[tuple[Phase, tuple[float, float] | None]]:
    """The straight runs the app drove for the tape (its `tape` phases), each with its T0 and T1 at
    rest, or None where the operator skipped it (the wheels never turned)."""
    enc = data.encoders
    right, left = wheel_angles(enc.right, data.ticks_per_rev), wheel_angles(enc.left, data.ticks_per_rev)
    return [
        (p, run_stamps(enc.t, right, left, p.t0, p.t1, data.nominal))
        for p in data.phases
        if p.name == TAPE_PHASE
    ]
