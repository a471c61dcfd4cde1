"""`labtool validate SESSION --params R_RIGHT,R_LEFT,WHEELBASE`: how well given parameters predict the camera.

Dead-reckons the validation phase (or --phase NAME) with the given and the
nominal parameters and compares with the camera (docs/cli.md, `validate --json`).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from labtool.export.tables import text_table, validation_rows
from labtool.kinematics.params import Params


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
    p.add_argument("--json", action="store_true", help="print the result object on stdout")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from labtool.estimation.validation import validate, validation_phase
    from labtool.session.reader import load

    params = Params.parse(args.params)  # before the session is read: a typing mistake first
    data = load(args.session)
    params = params.near(data.nominal, given=args.params, what="--params", robot="session")
    phase = validation_phase(data, args.phase)
    results = validate(data, {"given": params}, phase.name)
    obj: dict[str, Any] = {
        "session": data.id,
        "phase": phase.name,
        "params": params.as_dict(),
        "validation": {name: results[name].summary() for name in ("given", "nominal")},
    }
    if args.json:
        print(json.dumps(obj, indent=2))
        return 0
    print(
        f"session {data.id}, phase '{phase.name}', {obj['validation']['nominal']['distance']:.2f} m travelled"
    )
    print("\n".join(text_table(*validation_rows(obj))))  # the rows estimate and the app print
    return 0
