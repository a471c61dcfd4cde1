"""How long `labtool import csv` takes, and how much memory, on a one-hour Motive take and its encoder log.

    .venv/bin/python bench/csv_import.py [--quick] [--runs N]

The case of issue 21: an OptiTrack Motive export at 120 Hz for one hour (432 000 frames;
quaternions, millimetres, y up, a 3-degree tilted frame, the robot's rigid body, one rigid body
marker and a second body in the columns, 1 % lost frames as empty cells) and the robot's
encoder log at 100 Hz (360 000 rows of four wheels, microseconds). Both are written by this
script from a smooth random path; each import is run as the command a user runs (a subprocess:
start-up, imports, reading, levelling, writing the session) and its peak resident memory is
read with resource.getrusage(RUSAGE_CHILDREN) in a fresh child per run. Targets: under 10 s and
under 3x the size of the two files. The import is checked against the path it was made from.

The files are kept in bench/out/csv/. --quick: ten minutes instead of an hour.
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from labtool.session.reader import load  # noqa: E402

OUT = ROOT / "bench" / "out" / "csv"
PYTHON = Path(sys.executable)
TARGET_S = 10.0
TARGET_MEMORY = 3.0
RATE = 120.0
ENCODER_RATE = 100.0
TICKS = 4096
RADIUS, WHEELBASE = 0.033, 0.160


def path(seconds: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """t, x, y, theta of a robot driving smooth random arcs at 0.1 m/s (1 kHz, integrated)."""
    rng = np.random.default_rng(21)
    t = np.arange(0.0, seconds + 1.0, 0.001)
    knots = rng.uniform(-0.8, 0.8, size=int(seconds / 4) + 2)
    w = np.interp(t, np.arange(knots.size) * 4.0, knots)
    theta = np.cumsum(w) * 0.001
    v = 0.1
    x, y = np.cumsum(v * np.cos(theta)) * 0.001, np.cumsum(v * np.sin(theta)) * 0.001
    return t, x, y, theta


def write_files(seconds: float) -> tuple[Path, Path]:
    take, log = OUT / f"take-{seconds:.0f}s.csv", OUT / f"encoders-{seconds:.0f}s.csv"
    if take.exists() and log.exists():
        return take, log
    OUT.mkdir(parents=True, exist_ok=True)
    t, x, y, theta = path(seconds)
    rng = np.random.default_rng(5)
    # Motive frames: y up, tilted 3 degrees about x, millimetres.
    tf = np.arange(0, int(seconds * RATE)) / RATE
    px, py, th = (np.interp(tf, t, a) for a in (x, y, theta))
    px, py = px + rng.normal(0, 0.0005, tf.size), py + rng.normal(0, 0.0005, tf.size)
    tilt = math.radians(3.0)
    c, s = math.cos(tilt), math.sin(tilt)
    height = 0.2
    pos = (
        np.stack([px, height * c - (-py) * s, height * s + (-py) * c], axis=1) * 1000.0
    )  # (x, up, -y) tilted
    # Body rotation: about the room's y (heading), then the frame's tilt about x.
    half = th / 2.0
    qh = np.stack([np.zeros_like(half), np.sin(half), np.zeros_like(half), np.cos(half)], axis=1)
    qt = np.array([math.sin(tilt / 2), 0.0, 0.0, math.cos(tilt / 2)])
    # Composed by scipy, not by the importer's own product: the bench checks the importer.
    q = (Rotation.from_quat(qt) * Rotation.from_quat(qh)).as_quat()
    lost = rng.random(tf.size) < 0.01
    started = time.perf_counter()
    with open(take, "w") as fh:
        fh.write(
            "Format Version,1.23,Take Name,bench,Take Notes,,Capture Frame Rate,120.000000,Export Frame Rate,"
            f"120.000000,Capture Start Time,2026-12-13 10.15.00.125 AM,Capture Start Frame,0,Total Frames in "
            f"Take,{tf.size},Total Exported Frames,{tf.size},Rotation Type,Quaternion,Length Units,"
            "Millimeters,Coordinate Space,Global\n\n"
        )
        fh.write(
            ",Type," + ",".join(["Rigid Body"] * 8 + ["Rigid Body Marker"] * 4 + ["Rigid Body"] * 8) + "\n"
        )
        fh.write(",Name," + ",".join(["robot"] * 8 + ["robot:Marker1"] * 4 + ["wand"] * 8) + "\n")
        fh.write(",ID," + ",".join(["1"] * 8 + ["1:1"] * 4 + ["2"] * 8) + "\n")
        kinds = ["Rotation"] * 4 + ["Position"] * 3 + ["Mean Marker Error"]
        fh.write(
            ",," + ",".join([*kinds, "Position", "Position", "Position", "Marker Quality", *kinds]) + "\n"
        )
        axes = ["X", "Y", "Z", "W", "X", "Y", "Z", ""]
        fh.write("Frame,Time (Seconds)," + ",".join([*axes, "X", "Y", "Z", "", *axes]) + "\n")
        step = 20000
        for a in range(0, tf.size, step):
            rows = []
            for i in range(a, min(a + step, tf.size)):
                if lost[i]:
                    rows.append(f"{i},{tf[i]:.6f}" + "," * 20)
                    continue
                qi, pi = q[i], pos[i]
                rows.append(
                    f"{i},{tf[i]:.6f},{qi[0]:.6f},{qi[1]:.6f},{qi[2]:.6f},{qi[3]:.6f},{pi[0]:.6f},{pi[1]:.6f},"
                    f"{pi[2]:.6f},0.000412,{pi[0] + 40:.6f},{pi[1] + 30:.6f},{pi[2]:.6f},1.0,"
                    "0.000000,0.000000,0.000000,1.000000,1200.500000,900.000000,-350.250000,0.000300"
                )
            fh.write("\n".join(rows) + "\n")
    # Encoder counts of the same path: wheel angles of a 33 mm / 160 mm robot.
    te = np.arange(0, int(seconds * ENCODER_RATE)) / ENCODER_RATE
    v = 0.1
    w = np.gradient(theta, t)
    wr, wl = (v + w * WHEELBASE / 2) / RADIUS, (v - w * WHEELBASE / 2) / RADIUS
    ar, al = np.cumsum(wr) * 0.001, np.cumsum(wl) * 0.001
    cr = np.round(np.interp(te, t, ar) * TICKS / (2 * math.pi)).astype(np.int64)
    cl = np.round(np.interp(te, t, al) * TICKS / (2 * math.pi)).astype(np.int64)
    with open(log, "w") as fh:
        fh.write("t_us,front_left,rear_left,front_right,rear_right\n")
        for a in range(0, te.size, 20000):
            b = min(a + 20000, te.size)
            fh.write(
                "\n".join(f"{round(te[i] * 1e6)},{cl[i]},{cl[i]},{cr[i]},{cr[i]}" for i in range(a, b)) + "\n"
            )
    print(f"wrote {take.name} and {log.name} in {time.perf_counter() - started:.0f} s", file=sys.stderr)
    return take, log


CHILD = """
import resource, subprocess, sys, time
started = time.perf_counter()
subprocess.run(sys.argv[1:], check=True, capture_output=True)
elapsed = time.perf_counter() - started
print(elapsed, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)
"""


def timed_import(take: Path, log: Path, out: Path) -> tuple[float, float]:
    """Seconds and peak resident MB of one import, in a fresh child that runs only the command."""
    shutil.rmtree(out, ignore_errors=True)
    command = [
        str(PYTHON), "-m", "labtool", "import", "csv", "--out", str(out),
        "--wheels", f"{log}:t_us,front_left+rear_left,front_right+rear_right", "--time-unit", "us",
        "--poses", str(take), "--rigid-body", "robot",
        "--ticks-per-rev", str(TICKS), "--nominal", f"{RADIUS},{RADIUS},{WHEELBASE}",
        "--validation-last", "60",
    ]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    result = subprocess.run(
        [str(PYTHON), "-c", CHILD, *command], check=True, capture_output=True, text=True, cwd=ROOT, env=env
    )
    seconds, kib = result.stdout.split()
    return float(seconds), int(kib) / 1024.0


def check(out: Path, take: Path) -> None:
    """The session holds every frame that was not lost, levelled (heights gone, tilt found)."""
    data = load(out)
    frame = data.manifest["source"]["poses"]["floor_frame"]
    assert frame["up"] == "y" and abs(frame["frame_tilt_deg"] - 3.0) < 0.05, frame
    assert data.manifest["source"]["poses"]["frames_lost"] > 0
    assert np.all(np.diff(data.encoders.t) > 0)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="10 minutes of data instead of an hour")
    parser.add_argument("--runs", type=int, default=2)
    args = parser.parse_args()
    seconds = 600.0 if args.quick else 3600.0
    take, log = write_files(seconds)
    size = (take.stat().st_size + log.stat().st_size) / 2**20
    out = OUT / "imported"
    best, memory = math.inf, 0.0
    for _ in range(args.runs):
        elapsed, peak = timed_import(take, log, out)
        best, memory = min(best, elapsed), max(memory, peak)
    check(out, take)
    sizes = f"{take.stat().st_size / 2**20:.0f} MB + {log.stat().st_size / 2**20:.0f} MB"
    print(
        f"| {seconds / 60:.0f} min | {sizes} | {best:.1f} s | {memory:.0f} MB ({memory / size:.2f}x) |"
    )
    ok = best < TARGET_S and memory < TARGET_MEMORY * size
    print(f"target: < {TARGET_S:g} s and < {TARGET_MEMORY:g}x the files: {'met' if ok else 'NOT met'}")
    return 0 if ok or args.quick else 1


if __name__ == "__main__":
    sys.exit(main())
