"""`labtool export SESSION --format FORMAT [--out PATH]`: the calibration in the form another tool reads.

The formats and the writing live in `labtool.export.formats`; this is the command line.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from labtool.export.formats import FORMATS, export, export_text
from labtool.files.text import printable


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "export",
        help="export the calibration (" + ", ".join(FORMATS) + ")",
        description="Write the session's calibration in another tool's format. Uses results.json "
        "(estimating first when there is none).",
    )
    p.add_argument("session", type=Path, help="session folder")
    p.add_argument("--format", required=True, choices=tuple(FORMATS), help="output format")
    p.add_argument(
        "--out", type=Path, help="output file (default: inside the session folder; '-' for stdout)"
    )
    p.add_argument("--method", help="which method's estimate (default: the session's default)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.out is not None and str(args.out) == "-":
        sys.stdout.write(export_text(args.session, args.format, args.method))
        return 0
    print(printable(export(args.session, args.format, args.out, args.method)))
    return 0
