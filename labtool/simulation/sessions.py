"""Synthetic sessions straight from the simulated world, with no real-time loop.

`labtool simulate` exists so that the estimators, the validation and the file
format can be exercised in seconds on data whose truth is known. It samples the
world as the lab would -- encoders polled every ~60 ms with jitter, camera
poses every ~50 ms with jitter and noise, headings wrapped as a tracker reports
them -- and writes the result through the same `Writer` a live run uses.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from drivers.counters import Int32Unwrapper
from drivers.sim.world import World, WorldParams
from labtool.errors import BadInput
from labtool.kinematics.params import Params
from labtool.kinematics.profiles import RobotProfile, load_profile
from labtool.planning.choice import default_validation_kind
from labtool.planning.paths import PATH_KINDS, SpeedSchedule, make_path
from labtool.session.writer import Writer

DEFAULT_TRUE = Params(0.00795, 0.00803, 0.0542)  # the truth used in docs/background/estimation.md


@dataclass
class SimulationConfig:
    """Everything that defines a simulated session; recorded in the manifest as `simulation`."""

    path: str = "generic"
    duration: float = 100.0
    validation_path: str | None = None
    validation: float = 60.0
    seed: int = 0
    true: Params = DEFAULT_TRUE
    sigma_xy: float = 0.002
    sigma_theta: float = math.radians(1.5)
    slip: float = 0.0
    encoder_period: float = 0.060
    encoder_jitter: float = 0.008
    camera_period: float = 0.050
    camera_jitter: float = 0.004
    missing: float = 0.0
    rtt: float = 0.008
    speed: float = 0.08
    pose0: tuple[float, float, float] = (0.0, 0.0, 0.3)
    profile: str = "khepera2"
    extra_manifest: dict = field(default_factory=dict)

    def check(self) -> None:
        if self.duration <= 0:
            raise BadInput("--duration must be positive (seconds of identification)")
        if self.validation < 0:
            raise BadInput("--validation must be zero or positive (seconds)")
        for name in ("sigma_xy", "sigma_theta", "slip", "missing", "encoder_jitter", "camera_jitter"):
            if getattr(self, name) < 0:
                raise BadInput(f"{name.replace('_', '-')} must not be negative")
        if not 0 <= self.missing < 1:
            raise BadInput("--missing is a fraction of camera frames, between 0 and 1")
        if min(self.encoder_period, self.camera_period) <= 0:
            raise BadInput("sampling periods must be positive")
        if self.encoder_jitter >= self.encoder_period / 2 or self.camera_jitter >= self.camera_period / 2:
            raise BadInput("jitter must stay below half the sampling period")
        if not self.true.is_physical():
            raise BadInput("--true needs three positive lengths in metres")
        for kind in (self.path, self.validation_path or "generic"):
            if kind not in PATH_KINDS:
                raise BadInput(f"unknown path '{kind}'; choose one of {', '.join(PATH_KINDS)}")


def sample_times(rng: np.random.Generator, t1: float, period: float, jitter: float) -> np.ndarray:
    """Sample instants over [0, t1]: one per period, each moved by up to +-jitter (a polled device)."""
    n = math.floor(t1 / period)
    return period * (np.arange(n) + 0.5) + rng.uniform(-jitter, jitter, size=n)


def simulate_session(out: Path | str, config: SimulationConfig) -> Path:
    """Write a complete simulated session to the folder `out` and return it."""
    config.check()
    profile: RobotProfile = load_profile(config.profile)
    rng = np.random.default_rng(config.seed)
    world = World(
        WorldParams(
            r_right=config.true.r_right,
            r_left=config.true.r_left,
            wheelbase=config.true.wheelbase,
            ticks_per_rev=profile.ticks_per_rev,
            slip=config.slip,
        ),
        seed=int(rng.integers(2**31)),
        pose0=config.pose0,
    )
    phases: list[tuple[str, float, float, SpeedSchedule]] = []
    # Closed-loop paths last a whole number of laps, so a phase lasts as long as its schedule.
    ident = make_path(config.path, config.duration, profile, seed=config.seed, speed=config.speed)
    phases.append(("identification", 0.0, ident.duration, ident))
    if config.validation > 0:
        val = make_path(
            config.validation_path or default_validation_kind(config.path),
            config.validation,
            profile,
            seed=config.seed + 1,
            speed=config.speed,
        )
        phases.append(("validation", ident.duration, ident.duration + val.duration, val))

    manifest = {
        "software": {"name": "labtool", "component": "simulate"},
        "simulation": {
            "true": config.true.as_dict(),
            "seed": config.seed,
            "noise": {
                "sigma_xy": config.sigma_xy,
                "sigma_theta": config.sigma_theta,
                "slip": config.slip,
                "missing": config.missing,
                "encoder_period": config.encoder_period,
                "encoder_jitter": config.encoder_jitter,
                "camera_period": config.camera_period,
                "camera_jitter": config.camera_jitter,
            },
            "pose0": list(config.pose0),
        },
        **config.extra_manifest,
    }
    robot = {
        "model": profile.model,
        "ticks_per_rev": profile.ticks_per_rev,
        "nominal": profile.nominal.as_dict(),
        "port": "simulated",
    }
    out = Path(out)
    writer = Writer(out, session_id=out.name, robot=robot, created=datetime.now(UTC), manifest=manifest)
    with writer:
        counters = (Int32Unwrapper(), Int32Unwrapper())
        t_end = phases[-1][2]
        enc_t = sample_times(rng, t_end, config.encoder_period, config.encoder_jitter)
        cam_t = sample_times(rng, t_end, config.camera_period, config.camera_jitter)
        events = sorted([(t, 0) for t in enc_t] + [(t, 1) for t in cam_t] + [(p[1], 2) for p in phases[1:]])
        phase_index = 0
        name, p0, p1, schedule = phases[0]
        writer.begin_phase(name, p0, schedule.description)
        left, right = schedule.at(0.0)
        world.set_wheel_speeds(left * profile.speed_unit, right * profile.speed_unit)
        writer.command(0.0, round(left), round(right))
        for t, what in events:
            world.advance_to(t)
            if what == 2:  # phase boundary
                writer.end_phase(p1)
                phase_index += 1
                name, p0, p1, schedule = phases[phase_index]
                writer.begin_phase(name, p0, schedule.description)
            elif what == 0:  # robot loop: read encoders, then send the next speeds
                raw_left, raw_right = world.counts()
                c_left, c_right = counters[0].update(raw_left), counters[1].update(raw_right)
                writer.encoder(t, c_left, c_right, config.rtt)
                left, right = schedule.at(t - p0)
                # Robot units are integers on the wire: the world gets what the robot would.
                cmd_l, cmd_r = round(left), round(right)
                world.set_wheel_speeds(cmd_l * profile.speed_unit, cmd_r * profile.speed_unit)
                writer.command(t, cmd_l, cmd_r)
            else:
                if config.missing and rng.random() < config.missing:
                    writer.pose(t, None, None, None, "missing")
                    continue
                x, y, theta = world.observe_pose(config.sigma_xy, config.sigma_theta)
                writer.pose(t, x, y, theta, "ok")
        writer.end_phase(p1)
        writer.finish("complete")
    return out
