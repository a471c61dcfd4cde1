"""Benchmark of `labtool run --record-video`: does keeping the video cost the control loop anything?

The same run twice -- without the video, then with it -- through the run facade, as `labtool
run` does: the real KheperaII driver, the simulated robot, the simulated camera rendering real
1024x768 frames at 20 Hz, the real tracker. The target (issue 22): a 10-minute run with the
video drops no control cycle (no late tick) and no encoder row compared with the same run
without it.

- real time (`--realtime`, the default): the simulated robot on a pseudo-terminal and the
  wall clock, so the video's thread competes with the control loop for the CPU and the disk
  as in the lab; the figures are the encoder rows, the late ticks, the encoder period's
  jitter, the video's frames and drops, and the CPU of the process.
- fast (`--fast`): the simulated clock; the two runs must then write the same rows byte for
  byte (the test suite checks a short one, tests/test_video.py).

    .venv/bin/python bench/video.py --minutes 10      # the target; 10 minutes a run, 20 minutes in all
    .venv/bin/python bench/video.py --minutes 1       # what docs/benchmarks.md reports
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from labtool.capture.rig import RigSpec
from labtool.capture.run import LabRun, RunRequest
from labtool.kinematics.profiles import load_profile
from labtool.planning.choice import phase_plans
from labtool.session.events import Progress
from labtool.session.reader import load


def one_run(
    folder: Path, *, seconds: float, realtime: bool, video: str | None, size: tuple[int, int]
) -> dict:
    profile = load_profile("khepera2")
    plans = phase_plans(profile, path="generic", duration=seconds, validation=0.0, seed=7)
    request = RunRequest(
        plans=plans,
        profile=profile,
        rig=RigSpec(seed=7, realtime=realtime, image_size=size),
        component="bench",
        out=folder,
        record_video=video,
    )
    late: list[int] = [0]

    def on(event: object) -> None:
        if isinstance(event, Progress):
            late[0] = event.late_ticks

    lab = LabRun(request)
    lab.subscribe(on)
    cpu0 = resource.getrusage(resource.RUSAGE_SELF)
    wall0 = time.perf_counter()
    outcome = lab.run()
    wall = time.perf_counter() - wall0
    cpu1 = resource.getrusage(resource.RUSAGE_SELF)
    data = load(folder)
    ident = data.select("identification")
    dt = np.diff(ident.encoders.t)
    record = json.loads((folder / "session.json").read_text()).get("video") or {}
    size_mb = sum(p.stat().st_size for p in folder.glob("video.*")) / 1e6
    return {
        "video": video or "off",
        "status": outcome.status,
        "phase_s": ident.duration,
        "wall_s": wall,
        "encoder_rows": len(ident.encoders),
        "expected_rows": round(ident.duration / 0.06),
        "late_ticks": late[0],
        "period_p50_ms": 1000 * float(np.median(dt)),
        "period_p99_ms": 1000 * float(np.percentile(dt, 99)),
        "period_max_ms": 1000 * float(dt.max()),
        "poses": len(ident.poses),
        "video_frames": record.get("frames", 0),
        "video_dropped": record.get("dropped", 0),
        "video_MB": size_mb,
        "cpu_cores": ((cpu1.ru_utime - cpu0.ru_utime) + (cpu1.ru_stime - cpu0.ru_stime)) / wall,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0, help="identification phase of each run")
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--fast", action="store_true", help="on the simulated clock")
    mode.add_argument("--realtime", action="store_true", help="on the wall clock (the default)")
    ap.add_argument("--size", default="1024x768")
    ap.add_argument("--codec", default="auto")
    args = ap.parse_args()
    size = tuple(int(v) for v in args.size.split("x"))
    realtime = not args.fast
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for video in (None, args.codec):
            folder = Path(tmp) / (video or "plain")
            rows.append(one_run(folder, seconds=60 * args.minutes, realtime=realtime, video=video, size=size))
            for p in folder.glob("video.*"):
                p.unlink()  # a 10-minute video is ~14 GB: not kept past its figures
    mode = "real time (pty)" if realtime else "fast (sim://)"
    print(f"{mode}, generic {args.minutes:g} min, camera {args.size}")
    for k in rows[0]:
        cells = [f"{r[k]:.4g}" if isinstance(r[k], float) else str(r[k]) for r in rows]
        print(f"{k:<16}" + "".join(f"{c:>16}" for c in cells))
    plain, video = rows
    claims = [
        ("both runs complete", plain["status"] == video["status"] == "complete"),
        ("no late tick with the video", video["late_ticks"] <= plain["late_ticks"]),
        ("no encoder row lost with the video", video["encoder_rows"] >= plain["encoder_rows"]),
        ("every tracked frame in the video or counted dropped",
         video["video_frames"] + video["video_dropped"] >= video["poses"]),
    ]
    failed = [name for name, ok in claims if not ok]
    for name in failed:
        print(f"FAILED: {name}", file=sys.stderr)
    if failed:
        sys.exit(1)


if __name__ == "__main__":
    main()
