"""Wheel speeds integrated to angles: does ml's std cover what the integration costs? (issue 21)

    .venv/bin/python bench/wheel_speeds.py [--seeds 1 2 3]      # 2-4 s a seed; 12 seeds by default

For each seed, a 60 s + 30 s simulated Khepera II session (`labtool simulate --duration 60
--validation 30 --seed S`) is written twice as a bag (tests/bag_cases.py): level, z-up, two
wheels' angles (the reference), and as a real motion-capture lab and a four-wheel base record it,
the four motors' rpm only (gear 30, 1 rpm, tilted y-up frame). The speeds are sampled two ways:
`before` (each the mean over the step before its stamp, imported with --speed-mean-before, the
rectangle rule) and `around` (the speed at the stamp, the trapezoid rule: here the counts'
difference over the encoder period centred on the stamp, whose jitter of a count the manifest's
per-step variance reads as speed changes at unknown moments, though its integral telescopes --
the walk model is an upper bound there). Printed per case: ml's distance from
the reference estimate and from the truth, in the std ml gives now (white noise, the encoders'
rounding and the integration's walk, `labtool.estimation.quantisation`) and in the std without
the walk (what ml gave before the walk was wired), and the ratio of the two stds; then per
window the largest distance from the counts, the RMS z against the truth and the coverage. Figures in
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
    wheels["integration"] = {**wheels["integration"], "walk_variance_rad2_per_s": NO_WALK._asdict()}
    source = {**manifest["source"], "wheels": wheels}
    return dataclasses.replace(data, manifest={**manifest, "source": source})


@dataclasses.dataclass
class Case:
    """One import of one seed: ml's errors against the two-wheel counts' estimate and the truth."""

    seed: int
    window: str
    vs_level: np.ndarray  # (speeds - counts) / std with the walk
    vs_level_old: np.ndarray  # the same in the std without it
    vs_truth: np.ndarray
    vs_truth_old: np.ndarray
    ratio: np.ndarray  # std with the walk / std without
    level_vs_truth: np.ndarray


def run(seed: int, folder: Path) -> list[Case]:
    session = simulate_session(folder / "sim", SimulationConfig(seed=seed, duration=60, validation=30))
    truth = load(session).truth.as_array()
    level = session_to_bag(session, folder / "level", "mcap")
    joints = ["--joints", "/joint_states", "--left-joint", LEFT, "--right-joint", RIGHT]
    assert (
        main(["import", "rosbag", str(level), "--out", str(folder / "level-s"), *joints, *POSE, *PHASES]) == 0
    )
    ref, ref_std = _ml(load(folder / "level-s"))
    cases = []
    for window in ("before", "around"):
        bag = real_world_bag(
            session, folder / f"speeds-{window}", "mcap", wheels="speeds", speed_window=window
        )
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
        _, std_old = _ml(_without_walk(data))
        cases.append(
            Case(
                seed,
                window,
                (est - ref) / std,
                (est - ref) / std_old,
                (est - truth) / std,
                (est - truth) / std_old,
                std / std_old,
                (ref - truth) / ref_std,
            )
        )
    return cases


def _z(values: np.ndarray) -> str:
    return " ".join(f"{v:+5.2f}" for v in values)


def _line(c: Case) -> str:
    return (
        f"seed {c.seed:2d} {c.window:6s}  vs counts: {_z(c.vs_level)}  (old std: {_z(c.vs_level_old)})"
        f"  vs truth: {_z(c.vs_truth)}  (old: {_z(c.vs_truth_old)})"
        f"  std new/old {' '.join(f'{r:4.2f}' for r in c.ratio)}"
        f"  counts vs truth: {_z(c.level_vs_truth)}"
    )


def _summary(cases: list[Case], window: str) -> list[str]:
    """Per parameter over the seeds: the largest distance from the counts' estimate, the truth's
    RMS z and the share within 1 and 2 std (coverage), with and without the walk."""
    mine = [c for c in cases if c.window == window]

    def stack(name: str) -> np.ndarray:
        return np.array([getattr(c, name) for c in mine])

    def cover(z: np.ndarray, k: float) -> str:
        return " ".join(f"{v:4.0%}" for v in np.mean(np.abs(z) <= k, axis=0))

    lines = [f"{window} ({len(mine)} seeds; r_right r_left wheelbase):"]
    for label, lv, tr in (
        ("with walk", "vs_level", "vs_truth"),
        ("old std  ", "vs_level_old", "vs_truth_old"),
    ):
        level, truth = stack(lv), stack(tr)
        lines.append(
            f"  {label}: max |vs counts| {' '.join(f'{v:4.2f}' for v in np.max(np.abs(level), axis=0))}"
            f"  truth RMS z {' '.join(f'{v:4.2f}' for v in np.sqrt(np.mean(truth**2, axis=0)))}"
            f"  within 1 std {cover(truth, 1.0)}  within 2 std {cover(truth, 2.0)}"
        )
    ratio = stack("ratio")
    counts = stack("level_vs_truth")
    lines.append(
        f"  std new/old median {' '.join(f'{v:4.2f}' for v in np.median(ratio, axis=0))}"
        f" (range {ratio.min():.2f}-{ratio.max():.2f});  the counts' own truth RMS z "
        f"{' '.join(f'{v:4.2f}' for v in np.sqrt(np.mean(counts**2, axis=0)))}"
    )
    return lines


def main_(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seeds", type=int, nargs="+", default=list(range(1, 13)))
    args = p.parse_args(argv)
    print("ml's error in its std (r_right r_left wheelbase)", flush=True)
    cases: list[Case] = []
    for seed in args.seeds:
        started = time.perf_counter()
        with tempfile.TemporaryDirectory() as tmp:
            for case in run(seed, Path(tmp)):
                cases.append(case)
                print(_line(case), flush=True)
        print(f"  ({time.perf_counter() - started:.0f} s)", file=sys.stderr)
    for window in ("before", "around"):
        print("\n".join(_summary(cases, window)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main_())
