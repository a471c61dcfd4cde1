"""`labtool estimate SESSION... [--method NAME] [--json] [--no-write] [--out FILE]`: the parameters,
uncertainty, validation.

stdout: the results tables (labtool/export/tables.py, the same the app shows), or
with --json the object of docs/cli.md; stderr: progress and warnings. Exit 5
with the identifiability sentence when the data cannot identify the
parameters (with --json the object is still printed, "ok": false).

Only a full estimate (every method) is written to the session's results.json, so that what
`labtool sessions` and the exports read is always the whole answer: `--method` prints without
writing, and `--no-write` prints a full estimate without writing (read-only data, scripts).

Several sessions of one robot are pooled into one estimate
(labtool/estimation/pooling.py); nothing is then written into them, and --out FILE
saves the object (for one session too).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from labtool.errors import BadInput, NotIdentifiable, WriteFailed
from labtool.files.text import printable
from labtool.kinematics.params import Params

TIME_OFFSET = {"auto": None, "on": True, "off": False}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "estimate",
        help="estimate wheel radii and wheelbase from a saved session; writes results.json",
        epilog="results.json is written for a full estimate of one session only: not with --method, not "
        "with --no-write, never for several sessions pooled.",
        description="Estimate r_right, r_left and wheelbase from a session with every method the data "
        "support (or one, with --method), with covariance, the Cramér-Rao bound of the session and the "
        "validation error of each. Lengths in metres in JSON, millimetres in the table.",
    )
    p.add_argument(
        "session", type=Path, nargs="+", help="session folder; several of one robot are pooled into one"
    )
    p.add_argument(
        "--method", help="only this method (ml, paper, four_param, rls, velocity, endpoints, umbmark)"
    )
    p.add_argument("--json", action="store_true", help="print the results object (docs/cli.md) on stdout")
    p.add_argument("--out", type=Path, metavar="FILE", help="also write the results object to FILE")
    p.add_argument(
        "--no-write",
        action="store_true",
        help="print only: leave the session folder as it is (no results.json)",
    )
    p.add_argument(
        "--time-offset",
        choices=tuple(TIME_OFFSET),
        default="auto",
        help="fit a camera-encoder time offset in ml: auto (only if significant, default), on, off",
    )
    p.add_argument(
        "--scale-std",
        type=float,
        metavar="FRACTION",
        help="the pose stream's metric-scale uncertainty, e.g. 0.0005 for a motion-capture system "
        "(default: camera.json's scale_std, else none); added to every interval",
    )
    p.add_argument(
        "--distance",
        action="append",
        default=[],
        metavar="T0,T1,METRES[,STD]",
        help="a tape-measured straight run: between T0 and T1 (session seconds, at rest at both ends) the "
        "robot drove METRES straight (STD default 0.001 m); repeatable, added to the session's own "
        "(docs/onboard.md)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from labtool import estimation
    from labtool.estimation.calibration_scale import check_scale_std
    from labtool.session.distances import parse_distance
    from labtool.session.reader import load

    if args.scale_std is not None:
        check_scale_std(args.scale_std)  # before the sessions are read: the user's typo first
    distances = tuple(parse_distance(text) for text in args.distance)
    started = time.perf_counter()
    folders = list(dict.fromkeys(args.session))
    if distances and len(folders) > 1:
        raise BadInput("--distance gives session seconds of one session; estimate that session alone")
    datas = [load(folder) for folder in folders]
    if distances:
        datas = [replace(datas[0], distances=datas[0].distances + distances)]
    methods = [args.method] if args.method else None
    offset = TIME_OFFSET[args.time_offset]
    if len(datas) == 1:
        results = estimation.estimate_session(datas[0], methods, time_offset=offset, scale_std=args.scale_std)
    else:
        results = estimation.estimate_sessions(datas, methods, time_offset=offset, scale_std=args.scale_std)
    if args.method:
        results = results.restricted(args.method)
    what = f"{len(datas)} sessions pooled" if len(datas) > 1 else "estimated"
    print(f"{what} in {time.perf_counter() - started:.2f} s", file=sys.stderr)
    truths = {d.truth for d in datas}
    truth = truths.pop() if len(truths) == 1 else None
    write = len(datas) == 1 and not (args.method or args.no_write)
    return publish(results, folders[0], as_json=args.json, truth=truth, write=write, out=args.out)


def publish(
    results: Any,
    folder: Path | None,
    *,
    as_json: bool,
    extra: dict[str, Any] | None = None,
    truth: Params | None = None,
    write: bool = True,
    out: Path | None = None,
) -> int:
    """Print the tables (or the JSON object), write results.json if `write` and the object to `out`
    if given, exit 5 when not identifiable.

    Shared by `estimate`, `replay` and `run`, so that all three print the same thing; the tables
    are labtool/export/tables.py's, the app's own. `truth` (a simulated session's) adds its row.
    A results.json that cannot be written (a full disk, a read-only folder, a link planted in its
    place) is a warning: the results are printed all the same.
    """
    from labtool.export.tables import render_text
    from labtool.files.writing import write_atomic
    from labtool.session.writer import write_results

    obj = results.to_json()
    if extra:
        obj.update(extra)
    if write:
        try:
            write_results(folder, obj)
        except (WriteFailed, BadInput) as exc:
            print(f"labtool: results.json not written ({printable(exc)})", file=sys.stderr)
    if out is not None:
        write_atomic(out, json.dumps(obj, indent=2) + "\n")
    if as_json:
        print(json.dumps(obj, indent=2))
    elif results.ok:  # warnings quote the manifest's phase names: each line escaped
        print("\n".join(printable(line) for line in render_text(obj, truth=truth).split("\n")))
    if not results.ok:
        raise NotIdentifiable(results.message)
    return 0
