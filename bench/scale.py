"""The camera calibration's metric scale in the intervals (issue 20): coverage when the scale is off.

    .venv/bin/python bench/scale.py [--runs N] [--workers K] [--scale-std S] [--slip S]

Sessions of 100 s and 600 s from `labtool simulate` (2 mm / 1.5 degrees of camera noise, wheel slip
of 0.001 m per root metre by default) whose poses are then seen through a calibration whose metric
scale is off by a factor 1 + e, e drawn from N(0, S) per session (a board printed e too large puts
every distance e too large), with camera.json's `scale_std` = S, as `labtool camera floor` writes it
(labtool/vision/floor_scale.py). Printed per method and duration: the RMSE over the reported std,
and the 95 % coverage of the truth, with the scale carried (what labtool reports) and without it
(what it reported before). Figures in docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from labtool.estimation import estimate_session  # noqa: E402
from labtool.kinematics.params import Params  # noqa: E402
from labtool.session.reader import load  # noqa: E402
from labtool.simulation.sessions import SimulationConfig, simulate_session  # noqa: E402

METHODS = ("ml", "paper", "rls")
NOMINAL = np.array([0.008, 0.008, 0.053])


def truth_for(seed: int) -> Params:
    rng = np.random.default_rng(seed)
    r_r, r_l, b = NOMINAL * (1 + rng.choice([-1, 1], 3) * rng.uniform(0.01, 0.03, 3))
    return Params(r_r, r_l, b)


def run(job: tuple[int, float, float, float]) -> dict[str, Any]:
    seed, duration, scale_std, slip = job
    true = truth_for(seed)
    e = float(np.random.default_rng(90_000 + seed).normal(0.0, scale_std))
    with tempfile.TemporaryDirectory() as tmp:
        cfg = SimulationConfig(duration=duration, validation=0, seed=seed, true=true, slip=slip)
        data = load(simulate_session(Path(tmp) / "s", cfg))
    poses = replace(data.poses, x=data.poses.x * (1 + e), y=data.poses.y * (1 + e))
    seen = replace(data, poses=poses, camera={"scale_std": scale_std})
    with_scale = estimate_session(seen, list(METHODS), validation=False)
    without = estimate_session(seen, list(METHODS), validation=False, scale_std=0.0)
    truth = true.as_array()
    out: dict[str, Any] = {"e": e}
    for name in METHODS:
        for label, res in (("carried", with_scale), ("ignored", without)):
            est = res.estimates.get(name)
            if est is not None:
                out[f"{name}/{label}"] = {"z": ((est.params.as_array() - truth) / est.std).tolist()}
    out["dominates"] = (with_scale.noise.get("scale") or {}).get("dominates", [])
    return out


def table(rows: list[dict[str, Any]], duration: float) -> list[str]:
    lines = []
    for name in METHODS:
        for label in ("carried", "ignored"):
            z = np.array([r[f"{name}/{label}"]["z"] for r in rows if f"{name}/{label}" in r])
            if not len(z):
                continue
            rms = np.sqrt(np.mean(z**2, axis=0))
            cover = (np.abs(z) <= 1.96).mean(axis=0)
            lines.append(
                f"| {duration:.0f} s | {name} | {label} | {len(z)} | {', '.join(f'{v:.2f}' for v in rms)} | "
                f"{', '.join(f'{v * 100:.0f} %' for v in cover)} |"
            )
    dom = np.mean([bool(r["dominates"]) for r in rows]) * 100
    lines.append(f"| {duration:.0f} s | | named as dominating | {len(rows)} | in {dom:.0f} % of them | |")
    return lines


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=100, help="sessions of 100 s (a quarter as many of 600 s)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--scale-std", type=float, default=0.001, help="relative std of the scale error")
    ap.add_argument("--slip", type=float, default=0.001, help="wheel slip, m per root metre")
    args = ap.parse_args()
    started = time.perf_counter()
    print(f"# Calibration scale off by N(0, {args.scale_std:g}), slip {args.slip:g} m/sqrt(m)\n")
    print("| session | method | scale | sessions | RMS of error / std (rR, rL, b) | 95 % coverage |")
    print("|---|---|---|---|---|---|")
    with mp.Pool(args.workers) as pool:
        for duration, n in ((100.0, args.runs), (600.0, max(10, args.runs // 4))):
            rows = pool.map(run, [(s, duration, args.scale_std, args.slip) for s in range(n)])
            print("\n".join(table(rows, duration)), flush=True)
    print(f"\n({time.perf_counter() - started:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
