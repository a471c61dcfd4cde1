"""`labtool sessions [DIR]`: a table of saved sessions with status and headline results.

A folder that cannot be read is a row with status `unreadable` and, after the table, a line
with its reason; it never hides the others, and the listing still exits 0.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from labtool.files.text import printable
from labtool.session.listing import list_sessions

DEFAULT_ROOT = Path("sessions")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sessions", help="list saved sessions with status and headline results")
    p.add_argument(
        "dir", nargs="?", type=Path, default=DEFAULT_ROOT, help="folder of sessions (default ./sessions)"
    )
    p.add_argument("--json", action="store_true", help="one JSON object per session on stdout")
    p.set_defaults(func=run)


def _mm(value: object) -> str:
    return f"{float(value) * 1000:.3f}" if isinstance(value, int | float) else "-"


def run(args: argparse.Namespace) -> int:
    rows = list(list_sessions(args.dir))
    if args.json:
        for s in rows:
            print(
                json.dumps(
                    {
                        "id": s.id,
                        "folder": str(s.folder),
                        "status": s.status,
                        "phases": list(s.phases),
                        "duration": round(s.duration, 3),
                        "headline": s.headline,
                        "error": s.error,
                    }
                )
            )
        return 0
    if not rows:
        print(f"no sessions in {printable(args.dir)}")
        return 0
    header = ("id", "status", "phases", "duration", "method", "r_right mm", "r_left mm", "wheelbase mm")
    table = [header]
    for s in rows:
        h = s.headline or {}
        table.append(
            tuple(
                printable(cell)  # names and methods come from the folders' own files
                for cell in (
                    s.id,
                    s.status,
                    "+".join(s.phases) if s.phases else "-",
                    f"{s.duration:.1f} s" if s.error is None else "-",
                    str(h.get("method", "-")),
                    _mm(h.get("r_right")),
                    _mm(h.get("r_left")),
                    _mm(h.get("wheelbase")),
                )
            )
        )
    widths = [max(len(row[i]) for row in table) for i in range(len(header))]
    for row in table:
        print("  ".join(cell.ljust(w) for cell, w in zip(row, widths, strict=True)).rstrip())
    for s in rows:
        if s.error is not None:
            print(f"unreadable: {printable(s.folder)}: {printable(s.error)}")
    return 0
