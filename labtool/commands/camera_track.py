"""`labtool camera track VIDEO --calibration FILE (--tag ... | --marker ...) --out poses.csv`.

Tracks a recording made with any camera software into a poses.csv of the session format
(labtool.vision.video_track). The summary goes to stdout (JSON with --json), a progress bar to
stderr when it is a terminal; every bad input is one sentence.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from labtool.commands.numbers import number
from labtool.commands.path_options import add_marker_option
from labtool.errors import BadInput, Interrupted
from labtool.files.writing import write_atomic
from labtool.kinematics.marker import MarkerMount
from labtool.vision.camera_model import CameraModel
from labtool.vision.trackers import geometry_of, tracker_for
from labtool.vision.video_track import open_recording, track_recording


def register(steps: argparse._SubParsersAction) -> None:
    tr = steps.add_parser(
        "track",
        help="track a recorded video (or a folder of images) into poses.csv",
        description="Track the marker -- a printed tag or the two LEDs -- in every frame of a video "
        "OpenCV reads (or a folder of images) and write the poses in the session format "
        "(t,x,y,theta,status and the pixel columns); t is the frame's time in the video.",
    )
    tr.add_argument("video", type=Path, help="video file, or a folder of images")
    tr.add_argument("--calibration", type=Path, required=True, help="camera.json with the floor pose")
    add_marker_option(
        tr,
        "track two LEDs: their separation, the LED midpoint's offset from the axle midpoint forward and "
        "left (metres), the yaw (degrees)",
        tag=True,
    )
    tr.add_argument("--out", type=Path, required=True, help="poses.csv to write")
    tr.add_argument(
        "--fps",
        type=number("--fps", unit="frames/s", above=0.0, maximum=10_000.0, example="30"),
        help="frame rate, for a folder of images or a video whose container does not say",
    )
    tr.add_argument("--json", action="store_true", help="print the summary as JSON")
    tr.set_defaults(func=run_track)


def run_track(args: argparse.Namespace) -> int:
    mount: MarkerMount | None = args.marker
    if mount is None:
        raise BadInput("camera track needs the marker: give --tag DICT:ID:SIZE or --marker SEP,FORWARD,LEFT")
    out: Path = args.out
    if out.is_dir():
        raise BadInput(f"--out {out} is a folder: give the poses.csv file to write")
    if not out.parent.is_dir():
        raise BadInput(f"--out {out}: the folder {out.parent} does not exist")
    camera = CameraModel.load(args.calibration)
    if not camera.has_floor:
        raise BadInput(f"{args.calibration} has no floor calibration yet: run 'labtool camera floor' first")
    tracker = tracker_for(camera, geometry_of(mount, args.marker_height))
    started = time.perf_counter()
    recording = open_recording(args.video, fps=args.fps)
    bar = _Bar(recording.total)
    try:
        tracked = track_recording(recording, tracker, on_frame=bar.update)
    finally:
        bar.close()
    write_atomic(out, tracked.poses_csv())
    counts = tracked.counts()
    n = len(tracked.results)
    summary: dict[str, Any] = {
        "out": str(out),
        "frames": n,
        **counts,
        "clock": recording.clock,
        "marker": mount.as_dict(),
        "height": tracker.height,
        "seconds": round(time.perf_counter() - started, 3),
        "interrupted": tracked.interrupted,
    }
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(
            f"{out}: {n} frames, {counts['ok']} ok, {counts['missing']} missing, {counts['rejected']} "
            f"rejected; t from {recording.clock}; {summary['seconds']:.1f} s"
        )
    if tracked.interrupted:
        raise Interrupted(f"interrupted: the {n} frames tracked so far are in {out}")
    return 0


class _Bar:
    """rich.progress on stderr when it is a terminal (nothing otherwise: logs get the summary)."""

    def __init__(self, total: int | None) -> None:
        self._bar: Any = None
        self._done = 0
        isatty = getattr(sys.stderr, "isatty", None)
        if not (isatty and isatty()):
            return
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

        self._bar = Progress(
            TextColumn("tracking"), BarColumn(bar_width=30), MofNCompleteColumn(), TimeRemainingColumn(),
            console=Console(file=sys.stderr, force_terminal=True, highlight=False),
            auto_refresh=False,
        )
        self._task = self._bar.add_task("tracking", total=total)
        self._bar.start()
        self._next = 0.0

    def update(self, done: int) -> None:
        self._done = done
        if self._bar is None:
            return
        now = time.monotonic()
        if now >= self._next:  # redrawn a few times a second, not per frame
            self._next = now + 0.2
            self._bar.update(self._task, completed=done, refresh=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.update(self._task, completed=self._done, total=self._done, refresh=True)
            self._bar.stop()
            self._bar = None
