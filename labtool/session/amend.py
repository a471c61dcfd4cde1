"""What is measured after a session was recorded: a tape-measured straight run added to its manifest.

The tape is read once the robot has stopped, so the length comes after the recording: `labtool
session add-distance` and the app's Run step both add it here, checked as the estimate will check
it (labtool/session/distances.py), so that a typo is refused now and not at the next estimate.
Only session.json changes, replaced atomically through the session writer; the recorded rows are
never touched, and a session still being recorded is refused (its writer owns the manifest).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

from labtool.errors import BadInput
from labtool.kinematics.odometry import wheel_angles
from labtool.session.data import Distance, Phase, SessionData
from labtool.session.distances import check_runs, records, run_stamps
from labtool.session.format import DISTANCES, TAPE_PHASE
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
    manifest = read_manifest(folder)
    if effective_status(folder, manifest) == "recording":  # before its rows: they are still coming
        raise BadInput(
            f"{folder}: session {manifest['id']} is still being recorded; add the distance once its run "
            "has ended"
        )
    data = load(folder)
    if not distances:
        return data.distances
    enc = data.encoders
    right, left = wheel_angles(enc.right, data.ticks_per_rev), wheel_angles(enc.left, data.ticks_per_rev)
    given = [(f"distances[{i}], already in the session", d) for i, d in enumerate(data.distances)]
    for i, d in enumerate(distances):
        given.append((names[i] if names is not None else f"{d.t0:g},{d.t1:g},{d.metres:g}", d))
    check_runs(enc.t, right, left, given, data.nominal)
    runs = [*data.distances, *(replace(d, source="session") for d in distances)]
    manifest = dict(data.manifest)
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
