"""The onboard calibration (issue 23): the robot's gyro and one tape-measured run, no camera.

    .venv/bin/python bench/onboard_gyro.py [--runs N] [--workers K] [--duration S] [--glitch RAD_S]

Sessions from `labtool simulate --reference imu` (a Khepera II whose radii and wheelbase are off
its nominal values by 1-3 % each, a 1 m straight run between two rests of 2 s measured with a
tape of 1 mm std, then the generic path; 120 s in all by default), each with a gyro of constant
bias drawn from +-0.2-0.5 deg/s and white noise of 0.2 deg/s on each sample at 100 Hz. Printed:
per parameter, the RMSE over the sessions against the Cramer-Rao bound of the model (at the
truth, the true gyro noise and the encoders' rounding as
the fit found it, the session's own motion; averaged in quadrature), the RMSE over the
reported std (std / RMSE, from the mean reported variance), the 95 % coverage, and the bias's
RMSE in deg/s. Targets (issue 23): RMSE <= 1.2x the bound, std/RMSE 0.8-1.2, bias within
0.02 deg/s. Figures in docs/benchmarks.md.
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
from labtool.estimation.methods import gyro  # noqa: E402
from labtool.estimation.preparation import estimation_phases  # noqa: E402
from labtool.estimation.preparation.wheels import angles_from_counts  # noqa: E402
from labtool.kinematics.params import PARAM_NAMES, Params  # noqa: E402
from labtool.session.reader import load  # noqa: E402
from labtool.simulation.sessions import SimulationConfig, simulate_session  # noqa: E402

NOMINAL = np.array([0.008, 0.008, 0.053])
SIGMA = math.radians(0.2)  # rad/s per sample, 100 Hz
HEAD = 2.0 + 2.0  # s of rest around the measured run (labtool.simulation.onboard.REST)


def truth_for(seed: int) -> tuple[Params, float]:
    rng = np.random.default_rng(seed)
    r_r, r_l, b = NOMINAL * (1 + rng.choice([-1, 1], 3) * rng.uniform(0.01, 0.03, 3))
    bias = math.radians(float(rng.choice([-1, 1]) * rng.uniform(0.2, 0.5)))
    return Params(r_r, r_l, b), bias


def _glitch(folder: Path, rate: float, seed: int) -> None:
    """One gyro sample, at a row drawn by the seed, replaced by `rate` rad/s: a glitch of the link."""
    lines = (folder / "imu.csv").read_text().splitlines()
    row = int(np.random.default_rng(seed + 10_000).integers(1, len(lines)))
    lines[row] = f"{lines[row].split(',')[0]},{rate!r}"
    (folder / "imu.csv").write_text("\n".join(lines) + "\n")


def run(job: tuple[int, float, float, float | None]) -> dict[str, Any]:
    seed, total, tape, glitch = job
    true, bias = truth_for(seed)
    speed = 0.08
    run_time = 1.0 / speed
    with tempfile.TemporaryDirectory() as tmp:
        cfg = SimulationConfig(
            reference="imu",
            duration=total - HEAD - run_time,
            validation=0,
            seed=seed,
            true=true,
            speed=speed,
            gyro_bias=bias,
            gyro_sigma=SIGMA,
            tape_std=tape,
        )
        folder = simulate_session(Path(tmp) / "s", cfg)
        if glitch is not None:
            _glitch(folder, glitch, seed)
        data = load(folder)
    res = estimate_session(data, ["gyro"], validation=False)
    est = res.estimates["gyro"]
    assert data.imu is not None
    wheels = angles_from_counts(data.encoders, data.ticks_per_rev)
    spans = [(p.t0, p.t1) for p in estimation_phases(data)]
    crlb = gyro.bound(wheels, data.imu, spans, data.distances, true, SIGMA, est.diagnostics["rounding_share"])
    return {
        "err": est.params.as_array() - true.as_array(),
        "var": np.diag(est.cov),
        "crlb": np.diag(crlb),
        "bias_err": est.diagnostics["gyro_bias"] - bias,
        "bias_std": est.diagnostics["gyro_bias_std"],
        "sigma": est.diagnostics["gyro_sigma"],
        "wild": est.diagnostics["wild_increments"],
        "increments": est.diagnostics["increments"],
        "duration": data.duration,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=100)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--duration", type=float, default=120.0, help="whole session, s (default 120)")
    ap.add_argument("--tape-std", type=float, default=0.001, help="the tape's std, m (default 0.001)")
    ap.add_argument("--glitch", type=float, help="one gyro sample a session set to this rate, rad/s")
    args = ap.parse_args()
    started = time.perf_counter()
    jobs = [(seed, args.duration, args.tape_std, args.glitch) for seed in range(args.runs)]
    if args.workers > 1:
        with mp.Pool(args.workers) as pool:
            rows = pool.map(run, jobs)
    else:
        rows = [run(job) for job in jobs]
    err = np.array([r["err"] for r in rows])
    var = np.array([r["var"] for r in rows])
    crlb = np.array([r["crlb"] for r in rows])
    rmse = np.sqrt(np.mean(err**2, axis=0))
    bound = np.sqrt(np.mean(crlb, axis=0))
    std = np.sqrt(np.mean(var, axis=0))
    cover = np.mean(np.abs(err) <= 1.96 * np.sqrt(var), axis=0)
    bias_err = np.degrees([r["bias_err"] for r in rows])
    bias_std = np.degrees([r["bias_std"] for r in rows])
    sigma = np.degrees([r["sigma"] for r in rows])
    print(
        f"{len(rows)} sessions of {np.mean([r['duration'] for r in rows]):.1f} s, gyro bias 0.2-0.5 deg/s, "
        f"noise {math.degrees(SIGMA):.2f} deg/s at 100 Hz, one 1 m run ({args.tape_std * 1000:g} mm): "
        f"{time.perf_counter() - started:.0f} s"
    )
    print(f"{'parameter':<10} {'RMSE um':>9} {'bound um':>9} {'RMSE/bound':>10} {'std/RMSE':>9} {'95 %':>6}")
    for i, name in enumerate(PARAM_NAMES):
        print(
            f"{name:<10} {rmse[i] * 1e6:9.2f} {bound[i] * 1e6:9.2f} {rmse[i] / bound[i]:10.3f} "
            f"{std[i] / rmse[i]:9.3f} {cover[i] * 100:5.0f}%"
        )
    print(
        f"bias: RMSE {np.sqrt(np.mean(bias_err**2)):.4f} deg/s (max {np.max(np.abs(bias_err)):.4f}), "
        f"reported std {np.sqrt(np.mean(bias_std**2)):.4f} deg/s; noise found {np.mean(sigma):.3f} deg/s "
        f"(+-{np.std(sigma):.3f})"
    )
    wild = sum(r["wild"] for r in rows)  # the glitch screen on clean gyros: it should drop none
    print(f"wild increments dropped: {wild} of {sum(r['increments'] for r in rows) + wild}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
