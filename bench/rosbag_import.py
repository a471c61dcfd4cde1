"""How long `labtool import rosbag` takes on a one-hour bag, in each storage format.

    .venv/bin/python bench/rosbag_import.py [--quick]

The case of issue 15: one hour of sensor_msgs/JointState at 50 Hz and geometry_msgs/PoseStamped
at 100 Hz (180 000 + 360 000 messages), written by rosbags' own writers from a simulated session
(tests/bag_cases.py), imported with the command a user runs -- a subprocess, so Python start-up,
imports, reading the bag and writing the session folder all count. Target: under 10 s. Best of
3 per storage (ROS 1, ROS 2 sqlite3, ROS 2 MCAP), then the same recording with the ground truth
on /tf, and the in-process split between reading the bag and writing the folder. Every import
is checked against the session the bag was made from: the same counts, the same poses.

The session and the bags are made once and kept in bench/out/rosbag/ (a few minutes the first
time). --quick: ten minutes of data instead of an hour.
"""

from __future__ import annotations

import argparse
import math
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from bag_cases import LEFT, RIGHT, STORAGES, bag_path, session_to_bag  # noqa: E402

from labtool.importers.recording import PhaseRequest, RobotDescription, write_session  # noqa: E402
from labtool.importers.rosbag import BagSelection, JointWheels, PoseTopic, read_bag  # noqa: E402
from labtool.kinematics.profiles import load_profile  # noqa: E402
from labtool.session.reader import load  # noqa: E402
from labtool.simulation.sessions import SimulationConfig, simulate_session  # noqa: E402

OUT = ROOT / "bench" / "out" / "rosbag"
TARGET = 10.0


def recording(seconds: float) -> Path:
    """The simulated session: encoders at 50 Hz, camera at 100 Hz, the last 60 s a validation path."""
    folder = OUT / f"session-{seconds:.0f}s"
    if not (folder / "session.json").exists():
        shutil.rmtree(folder, ignore_errors=True)
        OUT.mkdir(parents=True, exist_ok=True)
        config = SimulationConfig(
            duration=seconds - 60.0,
            validation=60.0,
            encoder_period=0.02,
            encoder_jitter=0.002,
            camera_period=0.01,
            camera_jitter=0.001,
        )
        started = time.perf_counter()
        simulate_session(folder, config)
        print(f"simulated {seconds:.0f} s in {time.perf_counter() - started:.0f} s", file=sys.stderr)
    return folder


def bag(session: Path, storage: str, truth: str = "pose") -> Path:
    path = bag_path(OUT, storage, f"{session.name}-{storage}-{truth}")
    done = path if storage == "ros1" else path / "metadata.yaml"
    if not done.exists():
        shutil.rmtree(path, ignore_errors=True) if path.is_dir() else path.unlink(missing_ok=True)
        started = time.perf_counter()
        session_to_bag(session, path, storage, truth=truth)
        print(f"wrote {path.name} in {time.perf_counter() - started:.0f} s", file=sys.stderr)
    return path


def import_command(path: Path, out: Path, truth: str) -> list[str]:
    where = ["--tf", "world", "base_link"] if truth == "tf" else ["--pose", "/mocap/pose"]
    return [
        sys.executable, "-m", "labtool", "import", "rosbag", str(path), "--out", str(out),
        "--joints", "/joint_states", "--left-joint", LEFT, "--right-joint", RIGHT,
        *where, "--profile", "khepera2", "--validation-last", "60",
    ]  # fmt: skip


def timed_import(path: Path, truth: str, runs: int) -> tuple[float, Path]:
    best, out = math.inf, OUT / "imported"
    for _ in range(runs):
        shutil.rmtree(out, ignore_errors=True)
        started = time.perf_counter()
        subprocess.run(import_command(path, out, truth), check=True, capture_output=True)
        best = min(best, time.perf_counter() - started)
    return best, out


def check(imported: Path, source: Path) -> None:
    """The import holds the session's counts exactly and its poses to the digits the CSV keeps."""
    a, b = load(imported), load(source)
    assert a.ticks_per_rev == b.ticks_per_rev == 600
    assert np.array_equal(a.encoders.left, b.encoders.left)
    assert np.array_equal(a.encoders.right, b.encoders.right)
    ok = b.poses.is_ok
    assert np.allclose(a.poses.x, b.poses.x[ok], atol=1e-9) and np.allclose(
        a.poses.y, b.poses.y[ok], atol=1e-9
    )
    assert np.abs(np.angle(np.exp(1j * (a.poses.theta - b.poses.theta[ok])))).max() < 1e-6


def split(path: Path) -> tuple[float, float]:
    """In-process seconds of reading the bag and of writing the session folder."""
    profile = load_profile("khepera2")
    selection = BagSelection(JointWheels("/joint_states", LEFT, RIGHT), PoseTopic("/mocap/pose"))
    started = time.perf_counter()
    rec = read_bag(path, selection, profile.ticks_per_rev)
    read = time.perf_counter() - started
    out = OUT / "imported-split"
    shutil.rmtree(out, ignore_errors=True)
    robot = RobotDescription(profile.model, profile.nominal, profile.ticks_per_rev, "profile khepera2")
    started = time.perf_counter()
    write_session(out, rec, robot, PhaseRequest(validation_last=60.0), {})
    return read, time.perf_counter() - started


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="10 minutes of data instead of an hour")
    parser.add_argument("--runs", type=int, default=3)
    args = parser.parse_args()
    seconds = 600.0 if args.quick else 3600.0
    session = recording(seconds)
    data = load(session)
    print(
        f"{seconds / 60:.0f} min: {len(data.encoders)} JointState messages (50 Hz), "
        f"{int(data.poses.is_ok.sum())} pose messages (100 Hz)"
    )
    print(f"| bag | ground truth | size | import (best of {args.runs}) | read / write in-process |")
    print("| --- | --- | --- | --- | --- |")
    worst = 0.0
    for storage, truth in [*((s, "pose") for s in STORAGES), ("mcap", "tf")]:
        path = bag(session, storage, truth)
        size = sum(f.stat().st_size for f in path.iterdir()) if path.is_dir() else path.stat().st_size
        best, out = timed_import(path, truth, args.runs)
        check(out, session)
        inner = split(path) if truth == "pose" else None
        if truth == "pose":
            worst = max(worst, best)
        detail = f"{inner[0]:.1f} s / {inner[1]:.1f} s" if inner else "-"
        topic = "/tf world -> base_link" if truth == "tf" else "PoseStamped"
        print(f"| {storage} | {topic} | {size / 1e6:.0f} MB | {best:.1f} s | {detail} |")
    print(f"slowest JointState + PoseStamped import: {worst:.1f} s (target < {TARGET:g} s)")
    return 0 if worst < TARGET or args.quick else 1


if __name__ == "__main__":
    sys.exit(main())
