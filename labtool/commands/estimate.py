"""`labtool estimate SESSION [--method NAME] [--json]`: the parameters, their uncertainty and validation.

stdout: a short table (or with --json the object of docs/cli.md, which is also
written to the session's results.json); stderr: progress and warnings. Exit 5
with the identifiability sentence when the data cannot identify the
parameters (with --json the object is still printed, "ok": false).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from labtool.errors import NotIdentifiable, SessionWriteError

TIME_OFFSET = {"auto": None, "on": True, "off": False}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "estimate",
        help="estimate wheel radii and wheelbase from a saved session; writes results.json",
        description="Estimate r_right, r_left and wheelbase from a session with every method the data "
        "support (or one, with --method), with covariance, the Cramér-Rao bound of the session and the "
        "validation error of each. Lengths in metres in JSON, millimetres in the table.",
    )
    p.add_argument("session", type=Path, help="session folder")
    p.add_argument(
        "--method", help="only this method (ml, paper, four_param, rls, velocity, endpoints, umbmark)"
    )
    p.add_argument("--json", action="store_true", help="print the results object (docs/cli.md) on stdout")
    p.add_argument(
        "--time-offset",
        choices=tuple(TIME_OFFSET),
        default="auto",
        help="fit a camera-encoder time offset in ml: auto (only if significant, default), on, off",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from labtool.estimation import estimate_session
    from labtool.session.reader import load

    started = time.perf_counter()
    data = load(args.session)
    methods = [args.method] if args.method else None
    results = estimate_session(data, methods, time_offset=TIME_OFFSET[args.time_offset])
    if args.method:
        results = results.restricted(args.method)
    print(f"estimated in {time.perf_counter() - started:.2f} s", file=sys.stderr)
    return publish(results, args.session, as_json=args.json)


def publish(results: Any, folder: Path, *, as_json: bool, extra: dict[str, Any] | None = None) -> int:
    """Write results.json, print the table (or the JSON object), exit 5 when not identifiable.

    Shared by `estimate`, `replay` and `run`, so that all three print and save the same thing.
    """
    from labtool.session.writer import write_results

    obj = results.to_json()
    if extra:
        obj.update(extra)
    try:
        write_results(folder, obj)
    except SessionWriteError as exc:
        print(f"labtool: results.json not written ({exc})", file=sys.stderr)
    if as_json:
        print(json.dumps(obj, indent=2))
    elif results.ok:
        print(format_table(obj))
    if not results.ok:
        raise NotIdentifiable(results.message)
    return 0


def _mm(v: float | None, digits: int = 4) -> str:
    return "-" if v is None else f"{v * 1000:.{digits}f}"


def format_table(obj: dict[str, Any]) -> str:
    """Nominal and each method, +- std, the std/CRLB ratio and the validation error; warnings below."""
    methods = obj["methods"]
    val = obj.get("validation")
    cv = obj.get("cross_validation")
    errors = val if val is not None else cv
    err_label = "val. max" if val is not None else "cv max"
    lines = [f"session {obj['session']}  (default: {obj['default']})"]
    head = f"{'method':<11} {'r_right mm':>18} {'r_left mm':>18} {'wheelbase mm':>18}  {'std/CRLB':>14}  "
    lines.append(head + f"{err_label + ' mm':>12}")
    nominal = obj["nominal"]

    def err(name: str) -> str:
        e = (errors or {}).get(name)
        return (
            f"{e['pos_max'] * 1000:12.1f}"
            if isinstance(e, dict) and e.get("pos_max") is not None
            else " " * 12
        )

    lines.append(
        f"{'nominal':<11} {_mm(nominal['r_right']):>18} {_mm(nominal['r_left']):>18} "
        f"{_mm(nominal['wheelbase'], 3):>18}  {'':>14}  {err('nominal')}"
    )
    for name, m in methods.items():
        if name == "four_param":
            row1 = m["implied"]["row1"]
            lines.append(
                f"{'four_param':<11} {_mm(row1['r_right']):>18} {_mm(row1['r_left']):>18} "
                f"{_mm(row1['wheelbase'], 3):>18}  {'(row 1)':>14}  {err(name)}"
            )
            continue
        std = m["std"]
        cells = [
            f"{_mm(m['r_right'])} ± {_mm(std['r_right'])}",
            f"{_mm(m['r_left'])} ± {_mm(std['r_left'])}",
            f"{_mm(m['wheelbase'], 3)} ± {_mm(std['wheelbase'], 3)}",
        ]
        ratio = m.get("crlb_ratio") or {}
        ratios = " ".join(
            "-" if ratio.get(k) is None else f"{ratio[k]:.1f}" for k in ("r_right", "r_left", "wheelbase")
        )
        lines.append(f"{name:<11} {cells[0]:>18} {cells[1]:>18} {cells[2]:>18}  {ratios:>14}  {err(name)}")
    crlb = obj.get("crlb")
    if crlb:
        lines.append(
            f"{'CRLB':<11} {'± ' + _mm(crlb['r_right']):>18} {'± ' + _mm(crlb['r_left']):>18} "
            f"{'± ' + _mm(crlb['wheelbase'], 3):>18}"
        )
    four = methods.get("four_param")
    if four:
        lines.append(
            f"4-parameter consistency c11 c22 + c12 c21 = {four['consistency']:.3g} "
            f"({four['consistency_relative'] * 100:+.2f} %, {abs(four['consistency_z'] or 0):.1f} sigma)"
        )
    ident = obj.get("identifiability") or {}
    if ident.get("condition") is not None:
        lines.append(f"step-1 condition {ident['condition']:.1f} (limit {ident.get('limit', 75):.0f})")
    if cv is not None:
        lines.append(f"no validation phase: errors are from {cv.get('kind')} over {cv.get('blocks')} blocks")
    if obj.get("default_reason"):
        lines.append(f"default {obj['default_reason']}")
    if obj["warnings"]:
        lines.append("warnings:")
        lines.extend(f"  - {w}" for w in obj["warnings"])
    return "\n".join(lines)
