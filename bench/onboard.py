"""References a robot carries (issue 23): a lidar's scan matcher, positions without a heading.

    .venv/bin/python bench/onboard.py [--runs N] [--workers K] [--only lidar|positions|positions-slip]

Sessions of a TurtleBot3 Burger from `labtool simulate --reference ...` (the generic path, 100 s of
identification, no validation phase, truths drawn 1-3 % off nominal per seed):

- lidar: a scan matcher's pose of a lidar 32 mm behind the axle, 4 mm left, yawed 1 degree, in its
  first scan's frame, drifting by 0.5 mm each way and 0.05 degrees per scan at 10 Hz. The yardstick
  is the Cramer-Rao bound of the relative model at the true noise (the source's drift per step, no
  slip, no white noise worth the name: `slip.fit.bound`), with the mount estimated. Printed: ml's
  RMSE over that bound, its std over its RMSE, the mount's RMS error, and the share of poses the
  screen dropped.
- positions: a point's position at 5 Hz with 2 mm of white noise and no heading, over 60 s of the
  generic path (which turns both ways). The yardstick is the Cramer-Rao bound of the positions-only
  model (`crlb.cramer_rao` on tracks without a heading: x and y rows only, each track's start heading
  a nuisance) at the truth and the true noise, with the point's offset from the axle estimated where
  ml estimated it. Printed: ml's RMSE over that bound, its std over its RMSE, the coverage, and the
  point's offset error (its yaw means nothing: a point has none).
- positions-slip: the same positions over 100 s of the generic path, the wheels slipping 1 mm per root
  metre rolled (SLIP, bench/accuracy.py's slip table's). The yardstick is the bound of the model with
  slip on positions only (`slip.fit.bound` on tracks without a heading: x and y rows, each pose's
  heading a latent variable) at the truth and the true noise, the point's offset estimated where ml
  estimated it. Printed besides: how many sessions ml fitted with slip, and the slip it found.

Figures in docs/benchmarks.md ("Onboard references").
"""

from __future__ import annotations

import argparse
import math
import multiprocessing as mp
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from labtool.estimation import estimate_session  # noqa: E402
from labtool.estimation.crlb import cramer_rao  # noqa: E402
from labtool.estimation.preparation import prepare  # noqa: E402
from labtool.estimation.slip.factors import Noise  # noqa: E402
from labtool.estimation.slip.fit import MIN_SLIP, bound  # noqa: E402
from labtool.kinematics.params import Params  # noqa: E402
from labtool.session.reader import load  # noqa: E402
from labtool.simulation.references import (  # noqa: E402
    LIDAR_DRIFT,
    LIDAR_MOUNT,
    POSITIONS_NOISE,
    REFERENCE_PERIODS,
)
from labtool.simulation.sessions import SimulationConfig, simulate_session  # noqa: E402

NOMINAL = np.array([0.033, 0.033, 0.160])
PROFILE = "turtlebot3_burger"
SLIP = 0.001  # m per root metre rolled: the positions-with-slip row (bench/accuracy.py's slip table's)


def truth_for(seed: int) -> Params:
    rng = np.random.default_rng(seed)
    r_r, r_l, b = NOMINAL * (1 + rng.choice([-1, 1], 3) * rng.uniform(0.01, 0.03, 3))
    return Params(r_r, r_l, b)


def _estimated(
    seed: int, reference: str, duration: float, slip: float = 0.0
) -> tuple[Params, Any, Any, Any, Any]:
    """The seed's truth, its simulated session seen by `reference` (the wheels slipping `slip` m per
    root metre rolled), ml's results on it, ml's estimate and the tracks it fitted."""
    true = truth_for(seed)
    with tempfile.TemporaryDirectory() as tmp:
        cfg = SimulationConfig(
            duration=duration,
            validation=0,
            seed=seed,
            true=true,
            profile=PROFILE,
            reference=reference,
            camera_period=REFERENCE_PERIODS[reference],
            slip=slip,
        )
        data = load(simulate_session(Path(tmp) / "s", cfg))
    res = estimate_session(data, ["ml"], validation=False)
    ts = prepare(data).counts  # the tracks the estimate fitted
    assert ts is not None
    return true, data, res, res.estimates["ml"], ts


def lidar(seed: int) -> dict[str, Any]:
    true, data, res, est, ts = _estimated(seed, "lidar", 100.0)
    dx, dth = LIDAR_DRIFT
    noise = Noise(1e-6, 1e-6, MIN_SLIP, MIN_SLIP, dx**2, dth**2)
    crlb = np.sqrt(np.diag(bound(ts.tracks, true, noise, marker=LIDAR_MOUNT.offsets)))
    m = est.marker
    mount = np.array(m.correction) - np.array(LIDAR_MOUNT.offsets) if m is not None else np.full(3, np.nan)
    poses = int(np.sum(data.poses.is_ok & (data.poses.t <= data.phases[0].t1)))
    return {
        "err": (est.params.as_array() - true.as_array()).tolist(),
        "std": est.std.tolist(),
        "crlb": crlb.tolist(),
        "mount": mount.tolist(),
        "dropped": int(res.checks.get("outlier_poses_dropped", 0))
        + int(res.checks.get("heading_flips_dropped", 0))
        + int(res.checks.get("undecided_headings_dropped", 0)),
        "poses": poses,
        "model": est.diagnostics.get("model"),
    }


def positions(seed: int) -> dict[str, Any]:
    true, data, res, est, ts = _estimated(seed, "positions", 60.0)
    fitted = est.marker is not None and est.marker.estimated
    # The simulated point is the configured one (the axle): its true correction is none.
    bound = cramer_rao(ts.tracks, true, POSITIONS_NOISE, 1.0, marker=(0.0, 0.0, 0.0) if fitted else None)
    m = est.marker
    mount = np.array(m.correction) if m is not None and fitted else np.full(3, np.nan)
    mount[2] = 0.0  # a point's yaw: none to get wrong
    return {
        "err": (est.params.as_array() - true.as_array()).tolist(),
        "std": est.std.tolist(),
        "crlb": bound.std.tolist(),
        "mount": mount.tolist(),
        "dropped": int(res.checks.get("outlier_poses_dropped", 0)),
        "poses": int(np.sum(data.poses.is_ok)),
        "model": est.diagnostics.get("model"),
    }


def positions_slip(seed: int) -> dict[str, Any]:
    """Positions only, the wheels slipping SLIP: ml against the bound of the model with slip (x and y
    rows, each pose's heading latent) at the truth and the true noise, the point's offset estimated
    where ml estimated it."""
    true, data, res, est, ts = _estimated(seed, "positions", 100.0, SLIP)
    fitted = est.marker is not None and est.marker.estimated
    noise = Noise(POSITIONS_NOISE, 1.0, SLIP**2, MIN_SLIP)  # sigma_theta: no factor has a heading row
    crlb = np.sqrt(np.diag(bound(ts.tracks, true, noise, marker=(0.0, 0.0, 0.0) if fitted else None)))
    m = est.marker
    mount = np.array(m.correction) if m is not None and fitted else np.full(3, np.nan)
    mount[2] = 0.0
    return {
        "err": (est.params.as_array() - true.as_array()).tolist(),
        "std": est.std.tolist(),
        "crlb": crlb.tolist(),
        "mount": mount.tolist(),
        "dropped": int(res.checks.get("outlier_poses_dropped", 0)),
        "poses": int(np.sum(data.poses.is_ok)),
        "model": est.diagnostics.get("model"),
        "slip": est.diagnostics.get("slip_m_per_sqrt_m"),
        "sigma_theta": res.noise.get("sigma_theta"),
    }


def report(name: str, rows: list[dict[str, Any]]) -> list[str]:
    err = np.array([r["err"] for r in rows])
    std = np.array([r["std"] for r in rows])
    crlb = np.array([r["crlb"] for r in rows])
    rmse = np.sqrt(np.mean(err**2, axis=0))
    ratio = rmse / np.sqrt(np.mean(crlb**2, axis=0))
    honest = np.sqrt(np.mean(std**2, axis=0)) / rmse
    cover = (np.abs(err / std) <= 1.96).mean(axis=0)
    dropped = sum(r["dropped"] for r in rows) / max(sum(r["poses"] for r in rows), 1)
    worst = max(r["dropped"] / max(r["poses"], 1) for r in rows)
    lines = [
        f"| {name} | {len(rows)} | {', '.join(f'{v:.2f}' for v in ratio)} | "
        f"{', '.join(f'{v:.2f}' for v in honest)} | {', '.join(f'{v * 100:.0f} %' for v in cover)} | "
        f"{dropped * 100:.2f} % (worst {worst * 100:.2f} %) |"
    ]
    slips = np.array([r["slip"] for r in rows if r.get("slip") is not None])
    if "slip" in rows[0]:
        share = f"{slips.size} of {len(rows)}"
        found = (
            ", ".join(f"{v * 1000:.2f}" for v in np.percentile(slips, [10, 50, 90])) if slips.size else "-"
        )
        lines.append(f"\nfitted with slip: {share}; slip found (10, 50, 90 %) {found} mm/sqrt(m)")
    mount = np.array([r["mount"] for r in rows if "mount" in r])
    if mount.size:
        rms = np.sqrt(np.nanmean(mount**2, axis=0))
        worst_m = np.nanmax(np.abs(mount), axis=0)
        lines.append(
            f"\nmount error RMS {rms[0] * 1000:.2f} mm forward, {rms[1] * 1000:.2f} mm left, "
            f"{math.degrees(rms[2]):.3f} deg yaw; worst {worst_m[0] * 1000:.2f} mm, "
            f"{worst_m[1] * 1000:.2f} mm, "
            f"{math.degrees(worst_m[2]):.3f} deg"
        )
    return lines


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=100)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--only", choices=("lidar", "positions", "positions-slip"), default=None)
    args = ap.parse_args()
    started = time.perf_counter()
    print(
        "| reference | sessions | ml RMSE / bound (rR, rL, b) | std / RMSE | 95 % coverage | poses dropped |"
    )
    print("|---|---|---|---|---|---|")
    jobs = [("lidar", lidar), ("positions", positions), ("positions-slip", positions_slip)]
    with mp.Pool(args.workers) as pool:
        for name, fn in jobs:
            if args.only and args.only != name:
                continue
            rows = pool.map(fn, range(args.runs))
            print("\n".join(report(name, rows)), flush=True)
    print(f"\n({time.perf_counter() - started:.0f} s, {args.workers} worker(s))")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
