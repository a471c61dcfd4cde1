"""Benchmark of the capture engine: a whole experiment in fast mode and in real time.

Fast mode: the real KheperaII driver over the in-process simulated robot and the
real tracker on rendered frames, on a simulated clock -- the figure is wall time.
Real time: the simulated robot behind a pseudo-terminal at 38400 baud, the camera
rendering at 20 Hz in its own thread -- the figures are the achieved encoder and
camera rates, their jitter, dropped samples and the CPU load of this process.

Both go through the run facade (`labtool.capture.run.LabRun`), as `labtool run` and the
app do. The wall-clock claims live here, not in the unit tests: fast mode must beat the
time it simulates, real time must take it, and the round trip over the pty stays near
the 8 ms that 38400 baud allows (exit status 1 if a claim fails).

    .venv/bin/python bench/run.py            # 100 s identification + 60 s validation
    .venv/bin/python bench/run.py --quick    # 20 s + 10 s
"""

from __future__ import annotations

import argparse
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
from labtool.session.reader import load


def one_run(folder: Path, *, realtime: bool, ident: float, val: float, size: tuple[int, int]) -> dict:
    profile = load_profile("khepera2")
    plans = phase_plans(profile, path="generic", duration=ident, validation=val, seed=7)
    request = RunRequest(
        plans=plans,
        profile=profile,
        rig=RigSpec(seed=7, realtime=realtime, image_size=size),
        component="bench",
        out=folder,
    )
    lab = LabRun(request)
    cpu0 = resource.getrusage(resource.RUSAGE_SELF)
    wall0 = time.perf_counter()
    outcome = lab.run()
    wall = time.perf_counter() - wall0
    cpu1 = resource.getrusage(resource.RUSAGE_SELF)
    stats = lab.rig.robot.stats
    data = load(folder)
    span = data.phases[-1].t1 - data.phases[0].t0
    enc_dt = np.diff(data.encoders.t)
    cam_dt = np.diff(data.poses.t)
    cpu = (cpu1.ru_utime - cpu0.ru_utime) + (cpu1.ru_stime - cpu0.ru_stime)
    return {
        "mode": "real time (pty)" if realtime else "fast (sim://)",
        "status": outcome.status,
        "simulated_s": span,
        "wall_s": wall,
        "encoder_hz": 1.0 / np.median(enc_dt),
        "encoder_p99_jitter_ms": 1000 * (np.percentile(enc_dt, 99) - np.median(enc_dt)),
        "camera_hz": 1.0 / np.median(cam_dt),
        "camera_p99_jitter_ms": 1000 * (np.percentile(cam_dt, 99) - np.median(cam_dt)),
        "poses_not_ok": int((~data.poses.is_ok).sum()),
        "camera_gaps": int(np.sum(cam_dt > 1.5 / 20.0)),
        "link_failures": stats.failures,
        "link_retries": stats.retries,
        "rtt_p50_ms": 1000 * float(np.median(data.encoders.rtt)),
        "cpu_load": cpu / wall,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="20 s + 10 s instead of 100 s + 60 s")
    ap.add_argument("--size", default="1024x768", help="simulated camera resolution")
    ap.add_argument("--skip-realtime", action="store_true")
    args = ap.parse_args()
    ident, val = (20.0, 10.0) if args.quick else (100.0, 60.0)
    size = tuple(int(v) for v in args.size.split("x"))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        rows.append(one_run(Path(tmp) / "fast", realtime=False, ident=ident, val=val, size=size))
        if not args.skip_realtime:
            rows.append(one_run(Path(tmp) / "rt", realtime=True, ident=ident, val=val, size=size))
    keys = list(rows[0])
    print(f"experiment: generic {ident:g} s + figure8 validation ~{val:g} s, camera {args.size}")
    for k in keys:
        cells = [f"{r[k]:.3g}" if isinstance(r[k], float) else str(r[k]) for r in rows]
        print(f"{k:<24}" + "".join(f"{c:>20}" for c in cells))
    failed = [claim for claim, ok in claims(rows) if not ok]
    for claim in failed:
        print(f"FAILED: {claim}", file=sys.stderr)
    if failed:
        sys.exit(1)


def claims(rows: list[dict]) -> list[tuple[str, bool]]:
    """What the engine promises about time, measured (the unit tests do not wait on a wall clock)."""
    out = []
    for r in rows:
        out.append((f"{r['mode']}: the run completes", r["status"] == "complete"))
        if r["mode"].startswith("fast"):
            out.append(("fast mode runs faster than the time it simulates", r["wall_s"] < r["simulated_s"]))
        else:
            out.append(("real time takes at least the time it drives", r["wall_s"] >= r["simulated_s"]))
            out.append(("the pty round trip stays under 20 ms (8 ms at 38400 baud)", r["rtt_p50_ms"] < 20.0))
            out.append(("encoders at the 60 ms period", abs(1000 / r["encoder_hz"] - 60.0) < 10.0))
    return out


if __name__ == "__main__":
    main()
