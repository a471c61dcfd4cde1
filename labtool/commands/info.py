"""`labtool info SESSION`: check a session folder against the format and summarise it.

Not in docs/cli.md's first table; added so an operator (or a colleague's
tool's author) can check that a folder is a valid session without running
an estimate. Read-only, like every reader.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from labtool.files.text import printable
from labtool.session.data import ImuData
from labtool.session.distances import run_line
from labtool.session.reader import load


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("info", help="check a session folder and summarise what it holds")
    p.add_argument("session", type=Path, help="session folder")
    p.add_argument("--json", action="store_true", help="print the summary as JSON on stdout")
    p.set_defaults(func=run)


def _count(t: np.ndarray, t0: float, t1: float) -> int:
    """Rows with t0 <= t <= t1 (t is in time order: the reader checked)."""
    return int(np.searchsorted(t, t1, side="right") - np.searchsorted(t, t0, side="left"))


def _imu(imu: ImuData | None) -> dict[str, object] | None:
    """imu.csv in a line's worth: a gyro is a heading reference, so whether one is there (and over which
    span) decides which estimate the session can give (docs/onboard.md)."""
    if imu is None:
        return None
    span = (float(imu.t[0]), float(imu.t[-1])) if len(imu) else (None, None)
    yaw = imu.yaw is not None and bool(np.isfinite(imu.yaw).any())
    return {"samples": len(imu), "t0": span[0], "t1": span[1], "yaw": yaw}


def run(args: argparse.Namespace) -> int:
    data = load(args.session)
    ok = data.poses.is_ok
    summary = {
        "session": data.id,
        "status": data.status,
        "reason": data.manifest.get("reason"),
        "ticks_per_rev": data.ticks_per_rev,
        "nominal": data.nominal.as_dict(),
        "phases": [
            {
                "name": p.name,
                "t0": p.t0,
                "t1": p.t1,
                "path": p.path,
                "encoders": _count(data.encoders.t, p.t0, p.t1),  # no copy of a day's columns
                "poses_ok": _count(data.poses.t[ok], p.t0, p.t1),
            }
            for p in data.phases
        ],
        "encoders": len(data.encoders),
        "poses": len(data.poses),
        "poses_ok": int(ok.sum()),
        "commands": 0 if data.commands is None else len(data.commands),
        "camera": data.camera is not None,
        "imu": _imu(data.imu),
        "distances": [d.record() for d in data.distances],
        "truth": None if data.truth is None else data.truth.as_dict(),
        "warnings": list(data.warnings),
    }
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    # The manifest's text (reason, phase names, path kinds) is the folder author's: escaped.
    reason = f", {printable(summary['reason'])}" if summary["reason"] else ""
    print(f"session   {data.id}  ({data.status}{reason})")
    print(
        f"robot     {data.ticks_per_rev:g} ticks/rev, nominal "
        + ", ".join(f"{k} {v * 1000:.3f} mm" for k, v in summary["nominal"].items())
    )
    for p in summary["phases"]:
        print(
            f"phase     {printable(p['name']):<15} {p['t0']:8.2f} s to {p['t1']:8.2f} s  "
            f"{printable(p['path'].get('kind', '-')):<14} {p['encoders']} encoder rows, {p['poses_ok']} poses"
        )
    imu = summary["imu"]
    if imu is not None:
        span = f", {imu['t0']:.2f} s to {imu['t1']:.2f} s" if imu["samples"] else ""
        yaw = " and yaw" if imu["yaw"] else ""
        print(f"imu       imu.csv: {imu['samples']} yaw-rate{yaw} samples{span}")
    for i, d in enumerate(data.distances):
        print(f"taped     {run_line(i, d)}")
    if summary["truth"]:
        print("truth     " + ", ".join(f"{k} {v * 1000:.3f} mm" for k, v in summary["truth"].items()))
    for w in data.warnings:
        print(f"warning   {printable(w)}")
    return 0
