"""Long sessions and the encoders' rounding (issue 20): each method's distance from the truth in its own std.

    .venv/bin/python bench/rounding.py                      # an hour at 20 Hz (about 1 min)
    .venv/bin/python bench/rounding.py --camera-period 0.008333 --encoder-period 0.02   # 120 Hz (5 min)

One simulated world (`labtool simulate --duration 3600 --validation 60 --seed 3`: the generic
path, 2 mm / 1.5 degrees of camera noise) read by the
Khepera II's encoders (600 ticks a revolution) and by encoders 100 times finer (the same counts
before the last rounding: the 600-tick session is the fine one's counts floor-divided by 100,
which is what `labtool simulate` writes). Printed: every method's error over its own std on both,
the rounding's covariance (`labtool.estimation.quantisation`) beside ml's white-noise std, on whole
tracks and on the 120 s windows ml fits (each with its own start pose; its covariance is the
white-noise one plus the rounding's). Figures in docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from labtool.estimation import estimate_session, pipeline  # noqa: E402
from labtool.estimation.methods import ml  # noqa: E402
from labtool.estimation.quantisation import encoder_covariance  # noqa: E402
from labtool.estimation.tracks import windows  # noqa: E402
from labtool.estimation.trajectory import TrajectoryModel, normal_equations  # noqa: E402
from labtool.session.reader import load  # noqa: E402
from labtool.simulation.sessions import SimulationConfig, simulate_session  # noqa: E402

FINE = 100
WINDOW = ml.ROUNDING_WINDOW


def fine_profile(folder: Path) -> Path:
    text = (ROOT / "labtool" / "kinematics" / "profiles" / "khepera2.toml").read_text(encoding="utf-8")
    text = text.replace("ticks_per_rev = 600", f"ticks_per_rev = {600 * FINE}")
    text = text.replace("unit_pulses_per_s = 100.0", f"unit_pulses_per_s = {100.0 * FINE}")
    path = folder / "khepera2-fine.toml"
    path.write_text(text, encoding="utf-8")
    return path


def coarse_copy(fine: Path, out: Path) -> Path:
    """The fine session as the Khepera II's encoders read it: counts floor-divided by FINE."""
    shutil.copytree(fine, out)
    with open(fine / "encoders.csv", encoding="utf-8", newline="") as fh:
        rows = list(csv.reader(fh))
    head = rows[0]
    li, ri = head.index("left"), head.index("right")
    with open(out / "encoders.csv", "w", encoding="utf-8", newline="\n") as fh:
        fh.write(",".join(head) + "\n")
        for row in rows[1:]:
            row[li], row[ri] = str(int(row[li]) // FINE), str(int(row[ri]) // FINE)
            fh.write(",".join(row) + "\n")
    manifest = json.loads((out / "session.json").read_text(encoding="utf-8"))
    manifest["robot"]["ticks_per_rev"] = 600
    (out / "session.json").write_text(json.dumps(manifest, indent=2), encoding="utf-8")
    return out


def zline(name: str, value: np.ndarray, std: np.ndarray, truth: np.ndarray) -> str:
    rel = (value / truth - 1) * 100
    z = (value - truth) / std
    return (
        f"  {name:34s} error % {rel[0]:+.4f} {rel[1]:+.4f} {rel[2]:+.4f}   "
        f"std % {std[0] / truth[0] * 100:.4f} {std[2] / truth[2] * 100:.4f}   "
        f"sigmas {z[0]:+5.1f} {z[1]:+5.1f} {z[2]:+5.1f}"
    )


def white_and_rounding(tracks, est, tick: float) -> tuple[np.ndarray, np.ndarray]:
    """ml's white-noise covariance and the rounding's, on these tracks at its estimate."""
    sigma = (float(est.diagnostics["sigma_xy"]), float(est.diagnostics["sigma_theta"]))
    fitted = est.marker is not None and est.marker.estimated
    model = TrajectoryModel(tracks, marker=fitted)
    marker = est.marker.correction if fitted else (0.0, 0.0, 0.0)
    z = model.pack(est.params, model.initial_poses(est.params, 0.0, marker), 0.0, marker)
    white = np.linalg.inv(normal_equations(model.blocks(z, sigma)).S)[:3, :3]
    return white, encoder_covariance(model, z, sigma, tick)[:3, :3]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=3600.0)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--validation", type=float, default=60.0, help="s (60: the session of issue 20)")
    ap.add_argument("--camera-period", type=float, default=0.05)
    ap.add_argument("--encoder-period", type=float, default=0.06)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        started = time.perf_counter()
        config = SimulationConfig(
            duration=args.duration,
            validation=args.validation,
            seed=args.seed,
            camera_period=args.camera_period,
            encoder_period=args.encoder_period,
            profile=str(fine_profile(folder)),
        )
        fine = simulate_session(folder / "fine", config)
        coarse = coarse_copy(fine, folder / "coarse")
        print(
            f"{args.duration:g} s, camera every {args.camera_period * 1000:g} ms, encoders every "
            f"{args.encoder_period * 1000:g} ms, seed {args.seed} "
            f"(simulated in {time.perf_counter() - started:.0f} s)"
        )
        for label, path, khepera in (
            ("600 ticks/rev (labtool simulate)", coarse, True),
            (f"{600 * FINE} ticks/rev", fine, False),
        ):
            data = load(path)
            truth = data.truth.as_array()
            res = estimate_session(data, validation=False)
            print(label)
            for name, est in res.estimates.items():
                print(zline(name, est.params.as_array(), est.std, truth))
            if khepera:
                ts = pipeline._plan(data).counts
                est = res.estimates["ml"]
                for name, tracks in (
                    ("whole tracks", ts.tracks),
                    ("ml's windows", windows(ts.tracks, WINDOW)),
                ):
                    white, rounding = white_and_rounding(tracks, est, ts.tick)
                    print(
                        f"  ml's std %, {name}: white {math.sqrt(white[0, 0]) / truth[0] * 100:.4f}, "
                        f"rounding {math.sqrt(rounding[0, 0]) / truth[0] * 100:.4f}"
                    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
