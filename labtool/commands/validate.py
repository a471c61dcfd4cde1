"""`labtool validate SESSION --params R_RIGHT,R_LEFT,WHEELBASE [--marker-pose ...]`: how well given
parameters predict the camera.

Dead-reckons the validation phase (or --phase NAME) with the given and the
nominal parameters and compares with the camera (docs/cli.md, `validate --json`),
the camera poses moved to the axle by the marker pose `labtool estimate` fitted
(results.json's, by default), so that the same parameters validate here as in
the estimate's validation block; the output names the marker pose it used.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from labtool.errors import BadInput
from labtool.export.tables import text_table, validation_marker_lines, validation_rows
from labtool.files.text import printable
from labtool.kinematics.marker import MarkerMount
from labtool.kinematics.params import Params

CHOICES = ("configured", "estimated")  # --marker-pose's words; anything else is FORWARD,LEFT[,YAW_DEG]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "validate",
        help="validation error of given parameters on a session's validation phase",
        description="Dead-reckon the validation phase with the given parameters and with the nominal "
        "ones, and compare with the camera: position and heading errors (metres, radians in JSON).",
    )
    p.add_argument("session", type=Path, help="session folder")
    p.add_argument(
        "--params",
        required=True,
        metavar="R_RIGHT,R_LEFT,WHEELBASE",
        help="metres, or with a unit: 7.95mm,8.03mm,54.2mm",
    )
    p.add_argument("--phase", help="validate on this phase instead of 'validation'")
    p.add_argument(
        "--marker-pose",
        type=marker_pose_option,
        metavar="configured|estimated|FORWARD,LEFT[,YAW_DEG]",
        help="the marker pose the camera poses are moved to the axle by: the one `labtool estimate` "
        "fitted (estimated: from results.json; the default where it has one, else configured), the "
        "tracker's (configured), or where the marker sits (metres, degrees)",
    )
    p.add_argument("--json", action="store_true", help="print the result object on stdout")
    p.set_defaults(func=run)


def marker_pose_option(text: str) -> str | MarkerMount:
    """`--marker-pose`'s value: a word, or the marker's pose as `--tag` takes it after the tag."""
    word = text.strip().lower()
    if word in CHOICES:
        return word
    if not any(c.isdigit() for c in text):  # a word mistyped, not numbers
        raise BadInput(
            f"--marker-pose {text!r}: give {' or '.join(CHOICES)}, or where the marker sits as "
            "FORWARD,LEFT[,YAW_DEG] (metres, degrees), e.g. 0.01,-0.005,2"
        )
    try:
        return MarkerMount.parse_pose(text)
    except BadInput as exc:
        raise BadInput(f"--marker-pose {printable(text)!r}: {exc}") from None


def run(args: argparse.Namespace) -> int:
    from labtool.estimation.result import jsonable
    from labtool.estimation.validation import marker_for, validate, validation_phase
    from labtool.session.reader import load
    from labtool.session.results import read_results

    params = Params.parse(args.params)  # before the session is read: a typing mistake first
    data = load(args.session)
    params = params.near(data.nominal, given=args.params, what="--params", robot="session")
    phase = validation_phase(data, args.phase)
    choice = args.marker_pose
    results = read_results(args.session) if choice is None or choice == "estimated" else None
    marker = marker_for(choice, data, results, folder=args.session)
    validated = validate(data, {"given": params}, phase.name, marker=marker)
    obj: dict[str, Any] = {
        "session": data.id,
        "phase": phase.name,
        "params": params.as_dict(),
        "validation": {name: validated[name].summary() for name in ("given", "nominal")},
        "validation_marker": marker.to_json(),
    }
    if args.json:  # strict JSON: a positions-only session's heading errors are null, not NaN
        print(json.dumps(jsonable(obj), indent=2, allow_nan=False))
        return 0
    print(
        f"session {data.id}, phase '{phase.name}', {obj['validation']['nominal']['distance']:.2f} m travelled"
    )
    print("\n".join(validation_marker_lines(obj)))
    print("\n".join(text_table(*validation_rows(obj))))  # the rows estimate and the app print
    return 0
