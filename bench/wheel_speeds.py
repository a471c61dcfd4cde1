"""Wheel speeds integrated to angles: does ml's std cover what the integration costs? (issue 21)

    .venv/bin/python bench/wheel_speeds.py [--seeds 3 4 5]      # about 20 s a seed

For each seed, a 60 s + 30 s simulated Khepera II session (`labtool simulate --duration 60
--validation 30 --seed S`) is written twice as a bag (tests/bag_cases.py): level, z-up, two
wheels' angles (the reference), and as a real motion-capture lab and a four-wheel base record it,
the four motors' rpm only (gear 30, 1 rpm, tilted y-up frame). The speeds are sampled two ways:
`before` (each the mean over the step before its stamp, imported with --speed-mean-before, the
rectangle rule) and `around` (the speed at the stamp, the trapezoid rule), whose integration
error the simulator's stepwise wheel speeds make largest. Printed per case: ml's distance from
the reference estimate and from the truth, in the std ml gives now (white noise, the encoders'
rounding and the integration's walk, `labtool.estimation.quantisation`) and in the std without
the walk (what ml gave before the walk was wired), and the ratio of the two stds. Figures in
docs/benchmarks.md ("Integrated wheel speeds").
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from bag_cases import LEFT, MOTORS, RIGHT, real_world_bag, session_to_bag  # noqa: E402

from labtool.cli import main  # noqa: E402
from labtool.estimation import estimate_session  # noqa: E402
from labtool.session.data import SessionData  # noqa: E402
from labtool.session.reader import load  # noqa: E402
from labtool.session.wheel_noise import NO_WALK  # noqa: E402
from labtool.simulation.sessions import SimulationConfig, simulate_session  # noqa: E402

KEYS = ("r_right", "r_left", "wheelbase")
PHASES = ["--profile", "khepera2", "--validation-last", "30"]
POSE = ["--pose", "/mocap/pose"]


def _ml(data: SessionData) -> tuple[np.ndarray, np.ndarray]:
    m = estimate_session(data, ["paper", "ml"]).to_json()["methods"]["ml"]
    return np.array([m[k] for k in KEYS]), np.array([m["std"][k] for k in KEYS])


def _without_walk(data: SessionData) -> SessionData:
    """The same session with the manifest's integration variance set to zero: ml as it was."""
    manifest = data.manifest
    wheels = dict(manifest["source"]["wheels"])
    wheels["integration"] = {**wheels["integration"], "step_angle_variance_rad2": NO_WALK._asdict()}
    source = {**manifest["source"], "wheels": wheels}
    return dataclasses.replace(data, manifest={**manifest, "source": source})


def run(seed: int, folder: Path) -> list[str]:
    session = simulate_session(folder / "sim", SimulationConfig(seed=seed, duration=60, validation=30))
    truth = load(session).truth.as_array()
    level = session_to_bag(session, folder / "level", "mcap")
    joints = ["--joints", "/joint_states", "--left-joint", LEFT, "--right-joint", RIGHT]
    assert main(["import", "rosbag", str(level), "--out", str(folder / "level-s"), *joints, *POSE, *PHASES]) == 0
    ref, ref_std = _ml(load(folder / "level-s"))
    lines = []
    for window in ("before", "around"):
        bag = real_world_bag(session, folder / f"speeds-{window}", "mcap", wheels="speeds", speed_window=window)
        motors = [
            f"--left-field=-{MOTORS[0]}:rpm,-{MOTORS[1]}:rpm",
            "--right-field",
            f"{MOTORS[2]}:rpm,{MOTORS[3]}:rpm",
        ]
        rule = ["--speed-mean-before"] if window == "before" else []
        out = folder / f"speeds-{window}-s"
        args = ["import", "rosbag", str(bag), "--out", str(out), "--speeds", *motors, "--speed-unit", "rpm"]
        assert main([*args, "--gear-ratio", "30", *rule, *POSE, *PHASES]) == 0
        data = load(out)
        est, std = _ml(data)
        _, std_before = _ml(_without_walk(data))

        def z(a: np.ndarray, b: np.ndarray, s: np.ndarray) -> str:
            return " ".join(f"{v:+5.2f}" for v in (a - b) / s)

        lines.append(
            f"seed {seed} {window:6s}  vs level: {z(est, ref, std)}  (old std: {z(est, ref, std_before)})"
            f"  vs truth: {z(est, truth, std)}  (old: {z(est, truth, std_before)})"
            f"  std new/old {' '.join(f'{r:4.2f}' for r in std / std_before)}"
            f"  level's own vs truth: {z(ref, truth, ref_std)}"
        )
    return lines


def main_(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[3, 4, 5])
    args = p.parse_args(argv)
    print("ml's error in its std (r_right r_left wheelbase)", flush=True)
    for seed in args.seeds:
        started = time.perf_counter()
        with tempfile.TemporaryDirectory() as tmp:
            for line in run(seed, Path(tmp)):
                print(line, flush=True)
        print(f"  ({time.perf_counter() - started:.0f} s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main_())
