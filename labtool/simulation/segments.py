"""Simulated sessions of the kinds `labtool simulate` does not make: for tests and benchmarks.

`labtool simulate` drives one identification path and one validation path
continuously. The estimators also read sessions made of many phases with
rests in between: endpoint sessions (poses only at rest, paper Sect. 3.2),
UMBmark squares driven clockwise and counter-clockwise, sessions with wheel
speeds instead of counts (Sect. 3.3), a camera whose clock lags, a marker
off the wheel axle. This builds them from the same independent simulated
world (drivers.sim.world), written through the same `session.Writer` a live
run uses, so the estimators read them exactly as they read real folders.
"""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from drivers.sim.world import World, WorldParams, wrap_angle
from labtool.kinematics.params import Params
from labtool.kinematics.profiles import load_profile
from labtool.planning.paths import SpeedSchedule, make_path
from labtool.session.format import ENCODERS
from labtool.session.writer import Writer
from labtool.simulation.sessions import DEFAULT_TRUE, sample_times


@dataclass
class Segment:
    """A stretch of the run: a named phase driving a schedule, or an unnamed rest (schedule None)."""

    name: str | None
    duration: float
    schedule: SpeedSchedule | None = None
    poses: bool = True  # does the camera report poses during this segment?
    path: dict[str, Any] | None = None


@dataclass
class SyntheticConfig:
    true: Params = DEFAULT_TRUE
    seed: int = 0
    sigma_xy: float = 0.002
    sigma_theta: float = math.radians(1.5)
    slip: float = 0.0
    encoder_period: float = 0.060
    encoder_jitter: float = 0.008
    camera_period: float = 0.050
    camera_jitter: float = 0.004
    camera_delay: float = 0.0  # s by which camera timestamps lag the moment the image shows
    marker_offset: float = 0.0  # m, tracked point to the left of the axle midpoint (violates the model)
    wheel_speeds: bool = False  # add speed_left, speed_right (ticks/s) to encoders.csv
    speed_noise: float = 0.0  # ticks/s, on the recorded speeds
    zero_counts: bool = False  # record constant counts (a robot that reports only speeds)
    pose0: tuple[float, float, float] = (0.0, 0.0, 0.3)
    profile: str = "khepera2"
    extra: dict[str, Any] = field(default_factory=dict)


def spin(duration: float, units: float = 4.0, direction: float = 1.0) -> SpeedSchedule:
    """Turning on the spot at `units` robot speed units per wheel."""
    return SpeedSchedule(
        "spin",
        np.array([0.0]),
        np.array([-direction * units]),
        np.array([direction * units]),
        duration,
        hold=True,
        description={"kind": "spin"},
    )


def straight(duration: float, units: float = 10.0) -> SpeedSchedule:
    return SpeedSchedule(
        "straight",
        np.array([0.0]),
        np.array([units]),
        np.array([units]),
        duration,
        hold=True,
        description={"kind": "straight"},
    )


def arc(duration: float, left: float, right: float) -> SpeedSchedule:
    return SpeedSchedule(
        "arc",
        np.array([0.0]),
        np.array([left]),
        np.array([right]),
        duration,
        hold=True,
        description={"kind": "arc", "left": left, "right": right},
    )


def simulate_segments(
    out: Path | str, segments: Sequence[Segment], config: SyntheticConfig | None = None
) -> Path:
    """Write a session of consecutive segments to the folder `out` and return it."""
    config = config or SyntheticConfig()
    profile = load_profile(config.profile)
    rng = np.random.default_rng(config.seed)
    world = World(
        WorldParams(
            config.true.r_right,
            config.true.r_left,
            config.true.wheelbase,
            ticks_per_rev=profile.ticks_per_rev,
            slip=config.slip,
        ),
        seed=int(rng.integers(2**31)),
        pose0=config.pose0,
    )
    starts = np.concatenate(([0.0], np.cumsum([s.duration for s in segments])))
    t_end = float(starts[-1])
    enc_t = sample_times(rng, t_end, config.encoder_period, config.encoder_jitter)
    cam_t = sample_times(rng, t_end, config.camera_period, config.camera_jitter)
    events = sorted([(t, 1) for t in enc_t] + [(t, 2) for t in cam_t] + [(float(s), 0) for s in starts[1:-1]])
    out = Path(out)
    manifest = {
        "software": {"name": "labtool", "component": "estimation.synthetic"},
        "simulation": {
            "true": config.true.as_dict(),
            "seed": config.seed,
            "noise": {
                "sigma_xy": config.sigma_xy,
                "sigma_theta": config.sigma_theta,
                "slip": config.slip,
                "camera_delay": config.camera_delay,
                "marker_offset": config.marker_offset,
            },
        },
        **config.extra,
    }
    robot = {
        "model": profile.model,
        "ticks_per_rev": profile.ticks_per_rev,
        "nominal": profile.nominal.as_dict(),
        "port": "simulated",
    }
    speeds: list[tuple[float, float]] = []
    k = profile.ticks_per_rev / (2.0 * math.pi)
    with Writer(
        out, session_id=out.name, robot=robot, created=datetime.now(UTC), manifest=manifest
    ) as writer:
        index = 0

        def enter(i: int) -> None:
            seg = segments[i]
            if seg.name:
                path = seg.path or (seg.schedule.description if seg.schedule else {"kind": "rest"})
                writer.begin_phase(seg.name, float(starts[i]), path)

        def leave(i: int) -> None:
            if segments[i].name:
                writer.end_phase(float(starts[i + 1]))

        def command(t: float) -> None:
            seg = segments[index]
            left, right = seg.schedule.at(t - starts[index]) if seg.schedule else (0.0, 0.0)
            world.set_wheel_speeds(round(left) * profile.speed_unit, round(right) * profile.speed_unit)

        enter(0)
        command(0.0)
        for t, what in events:
            world.advance_to(t)
            if what == 0:
                leave(index)
                index += 1
                enter(index)
                command(t)
            elif what == 1:
                left, right = world.counts()
                if config.zero_counts:
                    left = right = 0
                writer.encoder(t, left, right, 0.008)
                w_l, w_r = world.wheel_speeds()
                speeds.append(
                    (
                        w_l * k + config.speed_noise * rng.standard_normal(),
                        w_r * k + config.speed_noise * rng.standard_normal(),
                    )
                )
                command(t)
            else:
                stamp = t + config.camera_delay
                if not segments[index].poses or stamp >= t_end:
                    continue
                x, y, th = world.pose()
                x -= config.marker_offset * math.sin(th)
                y += config.marker_offset * math.cos(th)
                nx, ny, nt = rng.standard_normal(3)
                writer.pose(
                    stamp,
                    x + config.sigma_xy * nx,
                    y + config.sigma_xy * ny,
                    wrap_angle(th + config.sigma_theta * nt),
                    "ok",
                )
        leave(index)
    if config.wheel_speeds:
        _add_speed_columns(out / ENCODERS, speeds)
    return out


def _add_speed_columns(path: Path, speeds: list[tuple[float, float]]) -> None:
    with open(path, encoding="utf-8", newline="") as fh:
        rows = list(csv.reader(fh))
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(",".join([*rows[0], "speed_left", "speed_right"]) + "\n")
        for row, (sl, sr) in zip(rows[1:], speeds, strict=True):
            fh.write(",".join([*row, f"{sl:.4f}", f"{sr:.4f}"]) + "\n")
    os.replace(tmp, path)


# --------------------------------------------------------------------------- ready-made sessions


def endpoint_session(
    out: Path | str, config: SyntheticConfig | None = None, *, motions: int = 8, rest: float = 1.5
) -> Path:
    """Arcs of varied curvature both ways and straight runs, poses only at rest (paper Sect. 3.2)."""
    config = config or SyntheticConfig()
    rng = np.random.default_rng(config.seed + 7)
    segs: list[Segment] = [Segment(None, rest)]
    for i in range(motions):
        base = rng.uniform(6.0, 12.0)
        turn = rng.uniform(0.2, 0.9) * base * (1 if i % 2 == 0 else -1)
        if i % 4 == 3:
            turn = 0.0
        duration = float(rng.uniform(3.0, 6.0))
        segs.append(Segment("trajectory", duration, arc(duration, base - turn, base + turn), poses=False))
        segs.append(Segment(None, rest))
    return simulate_segments(out, segs, config)


def umbmark_session(
    out: Path | str,
    config: SyntheticConfig | None = None,
    *,
    runs: int = 3,
    side: float = 0.4,
    rest: float = 1.5,
) -> Path:
    """UMBmark: `runs` closed squares clockwise and as many counter-clockwise, resting in between."""
    config = config or SyntheticConfig()
    profile = load_profile(config.profile)
    segs: list[Segment] = [Segment(None, rest)]
    for direction in ("cw", "ccw"):
        for i in range(runs):
            # A duration shorter than a lap gives one whole lap (make_path rounds to whole laps).
            sched = make_path("square", 1.0, profile, side=side, direction=direction)
            segs.append(Segment(f"umbmark-{direction}-{i + 1}", sched.duration, sched))
            segs.append(Segment(None, rest))
    return simulate_segments(out, segs, config)
