"""`labtool simulate --out DIR`: a complete simulated session in seconds (docs/cli.md)."""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

from labtool.commands.numbers import number, true_params
from labtool.commands.path_options import (
    add_marker_option,
    add_path_options,
    add_profile_option,
    path_plan_from,
    profile_from,
)
from labtool.errors import BadInput
from labtool.simulation.core import MIN_TAPE_STD, default_truth
from labtool.simulation.references import REFERENCE_PERIODS, REFERENCES
from labtool.simulation.sessions import SimulationConfig, simulate_session


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "simulate",
        help="write a complete simulated session (no real-time loop; seconds to run)",
        description="Simulate a robot (a Khepera II, or any --profile) driven along a path, observed by "
        "an overhead camera, and save the session. The true parameters are stored in the manifest.",
    )
    p.add_argument("--out", required=True, type=Path, help="session folder to create")
    add_path_options(p)
    add_profile_option(p)
    add_marker_option(
        p,
        "where the marker really sits on the simulated robot (metres, degrees); the simulated tracker is "
        "told the profile's, so the poses are off the axle by the difference (default: the profile's)",
    )
    p.add_argument(
        "--true",
        metavar="R_RIGHT,R_LEFT,WHEELBASE",
        help="true parameters, metres or with a unit (default: the profile's nominal -0.6 %%, +0.4 %%, "
        "+2.3 %%; for the Khepera II 0.00795,0.00803,0.0542 = 7.95mm,8.03mm,54.2mm)",
    )
    p.add_argument(
        "--noise",
        default="0.002,1.5",
        metavar="XY,THETA_DEG",
        help="camera pose noise: position std in metres, heading std in degrees (default 0.002,1.5)",
    )
    p.add_argument("--noise-free", action="store_true", help="no pose noise and no jitter")
    p.add_argument(
        "--slip",
        type=number("--slip", unit="m per sqrt(m)", minimum=0.0, maximum=0.1, example="0.0005"),
        default=0.0,
        help="wheel slip, m per sqrt(m) rolled (default 0)",
    )
    p.add_argument(
        "--missing",
        type=number("--missing", unit="(a fraction of the camera frames)", minimum=0.0, maximum=0.99),
        default=0.0,
        help="fraction of camera frames lost (default 0)",
    )
    p.add_argument(
        "--encoder-period",
        type=number("--encoder-period", unit="s", minimum=0.001, maximum=1.0, example="0.06"),
        default=0.060,
        help="time between encoder readings, s (default 0.06)",
    )
    p.add_argument(
        "--camera-period",
        type=number("--camera-period", unit="s", minimum=0.001, maximum=1.0, example="0.05"),
        default=None,
        help="time between camera frames (or the --reference's poses), s (default 0.05; lidar 0.1, "
        "positions 0.2)",
    )
    p.add_argument(
        "--reference",
        choices=REFERENCES,
        default="camera",
        help="what reports the robot's pose: the overhead camera (default); lidar: a scan matcher's "
        "pose of a lidar mounted off the axle (--marker; default 32 mm behind it, 4 mm left, 1 degree), "
        "drifting by 0.5 mm and 0.05 degrees per scan at 10 Hz; positions: a point's position without a "
        "heading (UWB, a total station), --noise's XY std at 5 Hz; imu: no pose stream, the robot's own "
        "gyro (imu.csv) and a tape-measured straight run between two rests before the path",
    )
    onboard = p.add_argument_group("onboard reference (--reference imu, docs/onboard.md)")
    onboard.add_argument(
        "--gyro",
        default="0.3,0.2",
        metavar="BIAS_DEG,NOISE_DEG",
        help="the gyro's constant bias and the white noise on each sample, deg/s (default 0.3,0.2)",
    )
    onboard.add_argument(
        "--gyro-rate",
        type=number("--gyro-rate", unit="Hz", minimum=1.0, maximum=2000.0, example="100"),
        default=100.0,
        help="gyro samples per second (default 100)",
    )
    onboard.add_argument(
        "--run-length",
        type=number("--run-length", unit="m", minimum=0.05, maximum=20.0, example="1.0"),
        default=1.0,
        help="the straight run measured with the tape, m (default 1.0)",
    )
    onboard.add_argument(
        "--tape-std",
        type=number("--tape-std", unit="m", above=0.0, maximum=0.1, example="0.001"),
        default=0.001,
        help="the tape measure's error, m, above 0 (default 0.001; --noise-free: 1e-06)",
    )
    p.set_defaults(func=run)


def _gyro(text: str) -> tuple[float, float]:
    try:
        bias, noise = (float(v) for v in text.split(","))
    except ValueError:
        raise BadInput(f"--gyro '{text}' is not BIAS_DEG,NOISE_DEG, e.g. 0.3,0.2 (deg/s)") from None
    if not (math.isfinite(bias) and math.isfinite(noise)) or noise < 0 or abs(bias) > 90:
        raise BadInput("--gyro: the bias is at most 90 deg/s either way and the noise zero or positive")
    return math.radians(bias), math.radians(noise)


def _noise(text: str) -> tuple[float, float]:
    try:
        xy, theta_deg = (float(v) for v in text.split(","))
    except ValueError:
        raise BadInput(f"--noise '{text}' is not XY,THETA_DEG, e.g. 0.002,1.5") from None
    if not (math.isfinite(xy) and math.isfinite(theta_deg)) or xy < 0 or theta_deg < 0:
        raise BadInput("--noise values must be zero or positive")
    return xy, math.radians(theta_deg)


def run(args: argparse.Namespace) -> int:
    sigma_xy, sigma_theta = (0.0, 0.0) if args.noise_free else _noise(args.noise)
    gyro_bias, gyro_sigma = _gyro(args.gyro)
    if args.noise_free:
        gyro_sigma = 0.0
    profile = profile_from(args)  # a profile that cannot be read: one sentence before anything is simulated
    true = true_params(args.true, profile) if args.true is not None else default_truth(profile)
    config = SimulationConfig.from_plan(
        path_plan_from(args),
        profile=args.profile,
        marker=args.marker,
        true=true,
        sigma_xy=sigma_xy,
        sigma_theta=sigma_theta,
        slip=args.slip,
        missing=args.missing,
        encoder_period=args.encoder_period,
        camera_period=args.camera_period or REFERENCE_PERIODS[args.reference],
        reference=args.reference,
        gyro_bias=gyro_bias,
        gyro_sigma=gyro_sigma,
        gyro_period=1.0 / args.gyro_rate,
        tape_std=MIN_TAPE_STD if args.noise_free else args.tape_std,
        run_length=args.run_length,
    )
    if args.noise_free:
        config.encoder_jitter = 0.0
        config.camera_jitter = 0.0
    started = time.perf_counter()
    folder = simulate_session(args.out, config)
    print(
        f"simulated {args.duration:g} s + {args.validation:g} s in {time.perf_counter() - started:.1f} s",
        file=sys.stderr,
    )
    for t0, t1 in config.measured:
        print(f"measured run: {t0:g} s to {t1:g} s (in session.json distances)", file=sys.stderr)
    print(folder)
    return 0
