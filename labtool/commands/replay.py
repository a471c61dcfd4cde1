"""`labtool replay SESSION [--retrack [--calibration FILE] [--source pixels|video]] [--json]`: re-estimate.

With --retrack the poses are first re-derived from the stored LED pixels (or
the stored video, `--source video`: the frames `labtool run --record-video`
kept, tracked again) through a camera calibration -- the session's own
camera.json, or a new one given with --calibration. The session folder is
never modified, results.json included (a replay is a look at the session, not
a new estimate of record: `labtool estimate` writes that); with --json the
object printed says what was re-tracked.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from labtool.commands.path_options import add_marker_option
from labtool.errors import BadInput


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "replay",
        help="re-run tracking (with --retrack), estimation and validation on a saved session",
        description="Re-estimate and re-validate a saved session; with --retrack, re-map the stored LED "
        "pixels (or re-track the stored video) through a camera calibration first.",
    )
    p.add_argument("session", type=Path, help="session folder")
    p.add_argument("--retrack", action="store_true", help="re-derive the poses through a calibration")
    p.add_argument("--calibration", type=Path, help="camera.json to re-track with (default: the session's)")
    p.add_argument(
        "--source",
        choices=("auto", "pixels", "video"),
        default="auto",
        help="re-track from the LED pixels poses.csv kept, or from the session's video (tracked again); "
        "auto: the pixels when there are any",
    )
    add_marker_option(
        p,
        "re-track with the marker as mounted (LED separation, offset forward and left of the axle in metres, "
        "yaw in degrees; default: the one the session recorded)",
        tag=True,
    )
    p.add_argument("--json", action="store_true", help="print the results object (docs/cli.md) on stdout")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from labtool.commands.estimate import publish
    from labtool.estimation import estimate_session
    from labtool.session.reader import load
    from labtool.vision.retrack import load_calibration, retrack

    if args.calibration is not None and not args.retrack:
        raise BadInput("--calibration is for re-tracking: add --retrack")
    if args.source != "auto" and not args.retrack:
        raise BadInput("--source is for re-tracking: add --retrack")
    if args.marker is not None and not args.retrack:
        raise BadInput("--marker and --tag are for re-tracking (the poses are re-derived): add --retrack")
    if args.marker_height is not None and not args.retrack:
        raise BadInput("--marker-height is for re-tracking (the poses are re-derived on it): add --retrack")
    started = time.perf_counter()
    data = load(args.session)
    extra = {"replay": {"retracked": False}}
    if args.retrack:
        camera, source = load_calibration(data, args.calibration)
        data, note = retrack(data, camera, args.marker, marker_height=args.marker_height, source=args.source)
        extra["replay"] = {"retracked": True, "calibration": source, **note}
        print(
            f"labtool: re-tracked from {note['source']} through {source}: "
            f"{note['poses_ok_before']} -> {note['poses_ok_after']} ok poses",
            file=sys.stderr,
        )
    results = estimate_session(data)
    print(f"replayed in {time.perf_counter() - started:.2f} s", file=sys.stderr)
    return publish(results, args.session, as_json=args.json, extra=extra, truth=data.truth, write=False)
