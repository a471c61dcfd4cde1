"""`labtool session add-distance SESSION T0,T1,METRES[,STD]...`: what was measured after a run, added;
`labtool session remove-distance SESSION INDEX...`: a run recorded wrongly, taken out again.

A tape is read once the robot has stopped, so the length of a straight run comes after the
recording; `estimate --distance` uses one for a single estimate, this records it in the session
(session.json `distances`, replaced atomically; labtool/session/amend.py, which the app's Run step
uses too). Every run is checked against the wheels first and nothing is written unless all pass.
A run is removed by its index, as both commands and `info` print it (`1` or `distances[1]`).
stdout: the session's runs afterwards (JSON with --json); a bad run or a bad index is one line,
exit 2.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from labtool.files.text import printable

if TYPE_CHECKING:
    from labtool.session.data import Distance


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("session", help="add to a saved session the runs measured after it, or take them out")
    actions = p.add_subparsers(dest="session_command", metavar="ACTION")
    actions.required = True
    add = actions.add_parser(
        "add-distance",
        help="record tape-measured straight runs in a session (session.json distances)",
        description="Record in SESSION that between T0 and T1 (session seconds, the robot at rest at both "
        "ends) it drove a straight line of METRES, measured with a tape of standard deviation STD "
        "(default 0.001 m). The gyro method takes its scale from these runs (docs/onboard.md).",
    )
    add.add_argument("session", type=Path, help="session folder")
    add.add_argument("distance", nargs="+", metavar="T0,T1,METRES[,STD]", help="one or more measured runs")
    add.add_argument("--json", action="store_true", help="print the session's runs as JSON on stdout")
    add.set_defaults(func=run_add_distance)
    remove = actions.add_parser(
        "remove-distance",
        help="take tape-measured runs out of a session (session.json distances)",
        description="Remove from SESSION the tape-measured runs at INDEX, a run's number as 'labtool "
        "info' and add-distance print it (0 or distances[0]). The runs after a removed one move up: "
        "those printed afterwards are numbered anew.",
    )
    remove.add_argument("session", type=Path, help="session folder")
    remove.add_argument("index", nargs="+", metavar="INDEX", help="one or more runs, by index")
    remove.add_argument("--json", action="store_true", help="print the session's runs as JSON on stdout")
    remove.set_defaults(func=run_remove_distance)


def run_add_distance(args: argparse.Namespace) -> int:
    from labtool.session.amend import add_distances
    from labtool.session.distances import parse_distance

    given = [parse_distance(text, option="distance") for text in args.distance]
    runs = add_distances(args.session, given, names=[f"distance {text}" for text in args.distance])
    return _report(args, runs, "added", len(given), "without the new run")


def run_remove_distance(args: argparse.Namespace) -> int:
    from labtool.session.amend import remove_distances

    runs = remove_distances(args.session, args.index)
    return _report(args, runs, "removed", len(args.index), "with the removed run")


def _report(args: argparse.Namespace, runs: tuple[Distance, ...], change: str, count: int, stale: str) -> int:
    """The session's runs after a change, as both commands print them (`info` prints a run alike), and
    where its results.json would use the gyro's runs, one line on stderr that it is now stale."""
    from labtool.session.distances import run_line
    from labtool.session.format import IMU, RESULTS
    from labtool.session.reader import read_manifest

    folder = args.session
    if args.json:
        records = [d.record() for d in runs]
        session = read_manifest(folder)["id"]
        print(json.dumps({"session": session, change: count, "distances": records}))
    else:
        for i, d in enumerate(runs):
            print(run_line(i, d))
        if not runs:  # the last one removed: a word, not silence (stdout keeps one line per run)
            print(f"labtool: {printable(folder)} holds no tape-measured runs now", file=sys.stderr)
    if os.path.lexists(folder / RESULTS) and os.path.lexists(folder / IMU):
        print(
            f"labtool: {printable(folder / RESULTS)} was estimated {stale}; "
            f"'labtool estimate {printable(folder)}' updates it",
            file=sys.stderr,
        )
    return 0
