"""`labtool session add-distance SESSION T0,T1,METRES[,STD]...`: what was measured after a run, added.

A tape is read once the robot has stopped, so the length of a straight run comes after the
recording; `estimate --distance` uses one for a single estimate, this records it in the session
(session.json `distances`, replaced atomically; labtool/session/amend.py, which the app's Run step
uses too). Every run is checked against the wheels first and nothing is written unless all pass.
stdout: the session's runs after the addition (JSON with --json); a bad run is one line, exit 2.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from labtool.files.text import printable


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("session", help="add to a saved session what was measured after its run")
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


def run_add_distance(args: argparse.Namespace) -> int:
    from labtool.session.amend import add_distances
    from labtool.session.distances import parse_distance, run_line
    from labtool.session.format import IMU, RESULTS
    from labtool.session.reader import read_manifest

    given = [parse_distance(text, option="distance") for text in args.distance]
    runs = add_distances(args.session, given, names=[f"distance {text}" for text in args.distance])
    if args.json:
        records = [d.record() for d in runs]
        session = read_manifest(args.session)["id"]
        print(json.dumps({"session": session, "added": len(given), "distances": records}))
    else:
        for i, d in enumerate(runs):
            print(run_line(i, d))
    folder = args.session
    if os.path.lexists(folder / RESULTS) and os.path.lexists(folder / IMU):
        print(
            f"labtool: {printable(folder / RESULTS)} was estimated without the new run; "
            f"'labtool estimate {printable(folder)}' updates it",
            file=sys.stderr,
        )
    return 0
