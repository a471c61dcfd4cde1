"""The one session simulator: a run of segments in the simulated lab, written as a live run writes it.

Whole sessions (`labtool simulate`, `simulation.sessions`) and the segment
sessions the estimator tests need (endpoints, UMBmark squares, wheel speeds,
a lagging camera, `simulation.segments`) all go through `simulate_segments`
here, so they cannot drift apart: one world set-up, one merge of encoder
polls, camera frames and segment boundaries, one way of reading the counters
(unwrapped as the driver does, `drivers.counters.Int32Unwrapper`), every
command recorded, one manifest. The world is `drivers.sim.world`, an
independent implementation, so an estimator checked on these sessions is
checked against physics labtool did not write.

It samples the world as the lab would: encoders polled every ~60 ms with
jitter, each poll followed by the next speed command (integers on the wire:
the world gets what the robot would), camera poses every ~50 ms with jitter,
noise, losses and headings wrapped as a tracker reports them.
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

from drivers.counters import Int32Unwrapper
from drivers.sim.world import World, WorldParams
from labtool.errors import BadInput
from labtool.kinematics.marker import MarkerMount
from labtool.kinematics.params import Params
from labtool.kinematics.profiles import RobotProfile, load_profile
from labtool.planning.paths import SpeedSchedule
from labtool.session.format import ENCODERS
from labtool.session.writer import Writer
from labtool.simulation.references import (
    LIDAR_DRIFT,
    LIDAR_MOUNT,
    OTHER_POSES,
    REFERENCES,
    SOURCES,
    PositionTracker,
    ScanMatcher,
    reference_stream,
)

DEFAULT_TRUE = Params(0.00795, 0.00803, 0.0542)  # the truth used in docs/background/estimation.md
KHEPERA_NOMINAL = Params(0.008, 0.008, 0.053)
# m: the least tape std a simulated run carries (--noise-free's): session.json writes its metres to the
# micrometre, and a session's std must be above 0.
MIN_TAPE_STD = 1e-6


def default_truth(profile: RobotProfile) -> Params:
    """A robot as built, for any profile: its nominal values off by DEFAULT_TRUE's fractions of the
    Khepera II's (-0.6 %, +0.4 %, +2.3 %), so that every profile's simulation has something to find."""
    scale = DEFAULT_TRUE.as_array() / KHEPERA_NOMINAL.as_array()
    return Params.from_array(profile.nominal.as_array() * scale)


@dataclass
class LabConfig:
    """The simulated lab: the robot's truth, its wheels, the encoder polling and the camera.

    Recorded in the manifest as `simulation`, so a session carries the truth
    it was made from.
    """

    # The robot as built; None: the profile's nominal values off as the Khepera II's DEFAULT_TRUE is
    # (`default_truth`). A fixed Khepera truth under another profile's nominal values would be a robot
    # four times too small for its encoders, which the estimation's unit check refuses.
    true: Params | None = None
    seed: int = 0
    sigma_xy: float = 0.002  # m, camera position noise
    sigma_theta: float = math.radians(1.5)  # rad, camera heading noise
    slip: float = 0.0  # m per sqrt(m) rolled
    encoder_period: float = 0.060
    encoder_jitter: float = 0.008
    camera_period: float = 0.050
    camera_jitter: float = 0.004
    missing: float = 0.0  # fraction of camera frames without a pose
    rtt: float = 0.008  # s, the request-to-reply time recorded with each encoder poll
    camera_delay: float = 0.0  # s by which camera timestamps lag the moment the image shows
    # The marker as it really sits on the simulated robot (None: where the profile says, so the tracker,
    # which is told the profile's, is right). Another mount makes a session whose marker pose is unknown.
    marker: MarkerMount | None = None
    # Share of the session's time the body slides sideways (bursts of 1-3 s, either way) at
    # `strafe_speed` m/s: a robot that does not behave as a differential drive (`World.set_lateral_speed`).
    strafe: float = 0.0
    strafe_speed: float = 0.03
    wheel_speeds: bool = False  # add speed_left, speed_right (ticks/s) to encoders.csv
    speed_noise: float = 0.0  # ticks/s, on the recorded speeds
    zero_counts: bool = False  # record constant counts (a robot that reports only speeds)
    pose0: tuple[float, float, float] = (0.0, 0.0, 0.3)
    counts0: tuple[int, int] = (0, 0)  # raw (left, right) counters at the start, as G would set them
    profile: str = "khepera2"
    extra_manifest: dict[str, Any] = field(default_factory=dict)
    # What reports the poses (`simulation.references`): the overhead camera, a scan matcher's drifting
    # pose of a lidar (mounted at `marker`, default LIDAR_MOUNT; increments' noise `drift`), positions;
    # or ("imu") no pose stream at all but the robot's own gyro (imu.csv) and tape-measured straight
    # runs (docs/onboard.md).
    reference: str = "camera"
    drift: tuple[float, float] = LIDAR_DRIFT
    gyro_bias: float = math.radians(0.3)  # rad/s, the gyro's constant bias
    gyro_sigma: float = math.radians(0.2)  # rad/s, white noise on each gyro sample
    gyro_period: float = 0.01  # s between gyro samples (100 Hz)
    tape_std: float = 0.001  # m, the tape measure's error on each measured run (> 0: a session's std is)
    measured: tuple[tuple[float, float], ...] = ()  # (t0, t1) of the runs measured with the tape

    def __post_init__(self) -> None:
        if self.true is None:
            self.true = default_truth(load_profile(self.profile))
        if self.reference == "lidar" and self.marker is None:
            self.marker = LIDAR_MOUNT

    @property
    def truth(self) -> Params:
        assert self.true is not None  # set by __post_init__
        return self.true

    @property
    def camera_poses(self) -> bool:
        """Whether the session has a pose stream (poses.csv): every reference but the gyro's."""
        return self.reference != "imu"

    def check(self) -> None:
        """Refuse a lab that cannot be sampled, with the option to change."""
        if self.reference not in REFERENCES:
            raise BadInput(f"--reference is one of {', '.join(REFERENCES)}, not '{self.reference}'")
        if self.reference == "imu" and not (
            self.gyro_sigma >= 0
            and self.tape_std > 0
            and math.isfinite(self.gyro_bias)
            and self.gyro_period > 0
        ):
            raise BadInput(
                "the gyro's period and the tape's std (--tape-std) must be positive numbers, the gyro's "
                "noise zero or positive (a session's distances need a std above 0; --noise-free gives "
                f"{MIN_TAPE_STD:g} m)"
            )
        for name in ("sigma_xy", "sigma_theta", "slip", "missing", "encoder_jitter", "camera_jitter"):
            if getattr(self, name) < 0:
                raise BadInput(f"{name.replace('_', '-')} must not be negative")
        if self.speed_noise < 0 or self.rtt < 0:
            raise BadInput("speed noise and round-trip time must not be negative")
        if not 0 <= self.missing < 1:
            raise BadInput("--missing is a fraction of camera frames, between 0 and 1")
        if not 0 <= self.strafe < 1 or not self.strafe_speed >= 0:
            raise BadInput("strafe is a share of the time, between 0 and 1, at a speed of at least 0 m/s")
        if min(self.encoder_period, self.camera_period) <= 0:
            raise BadInput("sampling periods must be positive")
        for device, period, jitter in (
            ("encoder", self.encoder_period, self.encoder_jitter),
            ("camera", self.camera_period, self.camera_jitter),
        ):
            if jitter >= period / 2:
                raise BadInput(
                    f"the simulated {device} samples jitter by ±{jitter * 1000:g} ms, so its period must be "
                    f"over {2 * jitter:g} s (--{device}-period), not {period:g} s"
                )
        if not self.truth.is_physical():
            raise BadInput("--true needs three positive lengths in metres")
        if any(not -(2**31) <= c < 2**31 for c in self.counts0):
            raise BadInput("the start counts are signed 32-bit, as the robot's counters")

    def manifest(self, component: str) -> dict[str, Any]:
        return {
            "software": {"name": "labtool", "component": component},
            "simulation": {
                "true": self.truth.as_dict(),
                "seed": self.seed,
                "noise": {
                    "sigma_xy": self.sigma_xy,
                    "sigma_theta": self.sigma_theta,
                    "slip": self.slip,
                    "missing": self.missing,
                    "encoder_period": self.encoder_period,
                    "encoder_jitter": self.encoder_jitter,
                    "camera_period": self.camera_period,
                    "camera_jitter": self.camera_jitter,
                    "camera_delay": self.camera_delay,
                },
                **({"reference": "lidar", "drift": list(self.drift)} if self.reference == "lidar" else {}),
                "pose0": list(self.pose0),
                **({"strafe": {"share": self.strafe, "speed": self.strafe_speed}} if self.strafe else {}),
                "counts0": list(self.counts0),
                **({"marker": self.marker.record()} if self.marker is not None else {}),
                **({"imu": self._imu_record()} if self.reference == "imu" else {}),
            },
            **({"pose_source": SOURCES[self.reference].record()} if self.reference in OTHER_POSES else {}),
            **self.extra_manifest,
        }

    def _imu_record(self) -> dict[str, float]:
        return {
            "bias": self.gyro_bias,
            "sigma": self.gyro_sigma,
            "period": self.gyro_period,
            "tape_std": self.tape_std,
        }


@dataclass
class Segment:
    """A stretch of the run: a named phase driving a schedule, or an unnamed rest (schedule None)."""

    name: str | None
    duration: float
    schedule: SpeedSchedule | None = None
    poses: bool = True  # does the camera report poses during this segment?
    path: dict[str, Any] | None = None  # the phase's path description (default: the schedule's)


def sample_times(rng: np.random.Generator, t1: float, period: float, jitter: float) -> np.ndarray:
    """Sample instants over [0, t1]: one per period, each moved by up to +-jitter (a polled device)."""
    n = math.floor(t1 / period)
    return period * (np.arange(n) + 0.5) + rng.uniform(-jitter, jitter, size=n)


def strafing(seed: int, t1: float, share: float, speed: float) -> list[tuple[float, float, float]]:
    """(start, end, lateral speed) of the bursts of sideways sliding: 1-3 s each, either way, `share` of
    [0, t1] in all, spread at random. Their own random stream: a session without them is unchanged."""
    if share <= 0 or t1 <= 0:
        return []
    rng = np.random.default_rng([seed, 1009])
    total = share * t1
    lengths: list[float] = []
    while sum(lengths) < total:
        lengths.append(min(float(rng.uniform(1.0, 3.0)), total - sum(lengths)))
    gaps = rng.dirichlet(np.ones(len(lengths) + 1)) * (t1 - total)
    out, t = [], 0.0
    for gap, length in zip(gaps, lengths, strict=False):
        t += float(gap)
        out.append((t, t + length, speed * (1.0 if rng.random() < 0.5 else -1.0)))
        t += length
    return out


# Event kinds, in the order they are handled when two fall on the same instant.
_BOUNDARY, _ENCODER, _CAMERA, _STRAFE = 0, 1, 2, 3
GYRO_WINDOW = 0.001  # s: a gyro sample is the mean rate over a millisecond of the world's steps, centred


def simulate_segments(
    out: Path | str,
    segments: Sequence[Segment],
    config: LabConfig | None = None,
    *,
    component: str = "simulation",
) -> Path:
    """Write a session of consecutive segments to the folder `out` and return it.

    `component` is recorded as `software.component` (docs/session-format.md):
    the command or module that made the session.
    """
    config = config or LabConfig()
    config.check()
    if not segments or any(not s.duration > 0 for s in segments):
        raise BadInput("a simulated session needs segments of positive duration")
    profile = load_profile(config.profile)
    rng = np.random.default_rng(config.seed)
    world = World(
        WorldParams(
            r_right=config.truth.r_right,
            r_left=config.truth.r_left,
            wheelbase=config.truth.wheelbase,
            ticks_per_rev=profile.ticks_per_rev,
            slip=config.slip,
        ),
        seed=int(rng.integers(2**31)),
        pose0=config.pose0,
    )
    world.set_counts(*config.counts0)
    # Boundaries at the microseconds the writer records, so one phase ends where the next begins.
    starts = np.round(np.concatenate(([0.0], np.cumsum([s.duration for s in segments]))), 6)
    t_end = float(starts[-1])
    enc_t = sample_times(rng, t_end, config.encoder_period, config.encoder_jitter)
    cam_t = sample_times(rng, t_end, config.camera_period, config.camera_jitter)
    bursts = strafing(config.seed, t_end, config.strafe, config.strafe_speed)
    lateral = {t: v for a, b, speed in bursts for t, v in ((a, speed), (b, 0.0))}
    onboard = _Onboard(config, t_end)
    events = sorted(
        [(float(t), _ENCODER) for t in enc_t]
        + ([(float(t), _CAMERA) for t in cam_t] if config.camera_poses else [])
        + [(float(s), _BOUNDARY) for s in starts[1:-1]]
        + [(t, _STRAFE) for t in lateral]
    )
    out = Path(out)
    manifest = config.manifest(component)
    if bursts:
        manifest["simulation"]["strafe"]["bursts"] = [[round(a, 6), round(b, 6), v] for a, b, v in bursts]
    # The tracker is told the profile's marker: its poses are the point it believes is the axle. A lidar
    # or a positioning system is told nothing: its poses are of the point where it sits.
    if config.reference == "camera":
        manifest.setdefault("camera", {"source": "simulated", "marker": profile.marker.record()})
    reference = reference_stream(config, rng, profile.marker)
    writer = Writer(
        out,
        session_id=out.name,
        robot=_robot(profile),
        created=datetime.now(UTC),
        manifest=manifest,
        camera_poses=config.camera_poses,
    )
    run = _Run(world, writer, segments, starts, profile)
    speeds: list[tuple[float, float]] = []
    k = profile.ticks_per_rev / (2.0 * math.pi)  # ticks per radian
    with writer:
        run.enter(0)
        run.command(0.0)
        for t, what in events:
            world.advance_to(t)
            if what == _BOUNDARY:
                run.next_segment(t)
            elif what == _STRAFE:
                world.set_lateral_speed(lateral[t])
            elif what == _ENCODER:  # the robot loop: read the encoders, then send the next speeds
                left, right = run.read_counts()
                if config.zero_counts:
                    left = right = 0
                writer.encoder(t, left, right, config.rtt)
                if config.wheel_speeds:
                    w_l, w_r = world.wheel_speeds()
                    noise = config.speed_noise * rng.standard_normal(2) if config.speed_noise else (0, 0)
                    speeds.append((w_l * k + noise[0], w_r * k + noise[1]))
                run.command(t)
                onboard.pull(world)
            elif reference is not None:
                _reference_frame(writer, world, config, rng, t, t_end, segments[run.index].poses, reference)
            else:
                _camera_frame(writer, world, config, rng, t, t_end, segments[run.index].poses, profile.marker)
        world.advance_to(t_end)
        onboard.finish(world, writer)
        writer.command(t_end, 0, 0)  # the final stop, as a live run ends
        run.leave()
        writer.finish("complete", t=t_end)
    if config.wheel_speeds:
        _add_speed_columns(out / ENCODERS, speeds)
    return out


class _Onboard:
    """The robot's own gyro and the operator's tape, for a session observed without a camera.

    The gyro reports the true yaw rate (the mean over a millisecond of the world's steps, centred
    on its stamp: the world's heading moves with the slip, so the gyro sees the slip too), plus
    its constant bias and white noise; the tape measures the axle midpoint's displacement between
    the ends of each measured run, with its own error. Both read the world's 1 kHz steps, pulled
    at every encoder poll (`pull`), well within the history the world keeps.
    """

    def __init__(self, config: LabConfig, t_end: float) -> None:
        self.config = config
        self.t_end = t_end
        self.on = config.reference == "imu"
        self.rng = np.random.default_rng([config.seed, 23])
        self.trace: list[np.ndarray] = []
        self.last = -math.inf

    def pull(self, world: World) -> None:
        if self.on:
            steps = world.trace_since(self.last)
            if steps.size:
                self.trace.append(steps)
                self.last = float(steps[-1, 0])

    def finish(self, world: World, writer: Writer) -> None:
        if not self.on:
            return
        self.pull(world)
        t, x, y, theta = np.vstack(self.trace).T
        c = self.config
        half = 0.5 * GYRO_WINDOW
        stamps = c.gyro_period * np.arange(1, math.floor((self.t_end - half) / c.gyro_period) + 1)
        stamps = stamps[stamps - half >= t[0]]
        rate = (np.interp(stamps + half, t, theta) - np.interp(stamps - half, t, theta)) / GYRO_WINDOW
        measured = rate + c.gyro_bias + c.gyro_sigma * self.rng.standard_normal(stamps.size)
        writer.imu(np.round(stamps, 6).tolist(), measured.tolist())
        runs = []
        for t0, t1 in c.measured:
            dx = float(np.interp(t1, t, x) - np.interp(t0, t, x))
            dy = float(np.interp(t1, t, y) - np.interp(t0, t, y))
            length = math.hypot(dx, dy) + c.tape_std * float(self.rng.standard_normal())
            runs.append({"t0": t0, "t1": t1, "metres": round(length, 6), "std": c.tape_std})
        if runs:
            writer.update_manifest(distances=runs)


def _robot(profile: RobotProfile) -> dict[str, Any]:
    return {
        "model": profile.model,
        "ticks_per_rev": profile.ticks_per_rev,
        "nominal": profile.nominal.as_dict(),
        "port": "simulated",
    }


class _Run:
    """Where the simulated run is: the current segment, its phase, the counters as the driver reads them."""

    def __init__(
        self,
        world: World,
        writer: Writer,
        segments: Sequence[Segment],
        starts: np.ndarray,
        profile: RobotProfile,
    ) -> None:
        self.world = world
        self.writer = writer
        self.segments = segments
        self.starts = starts
        self.profile = profile
        self.index = 0
        self.counters = (Int32Unwrapper(), Int32Unwrapper())

    def enter(self, i: int) -> None:
        self.index = i
        seg = self.segments[i]
        if seg.name:
            path = seg.path or (seg.schedule.description if seg.schedule else {"kind": "rest"})
            self.writer.begin_phase(seg.name, float(self.starts[i]), path)

    def leave(self) -> None:
        if self.segments[self.index].name:
            self.writer.end_phase(float(self.starts[self.index + 1]))

    def next_segment(self, t: float) -> None:
        self.leave()
        self.enter(self.index + 1)
        self.command(t)

    def read_counts(self) -> tuple[int, int]:
        """The counters as the driver reports them: continuous past the robot's 32-bit roll-over."""
        raw_left, raw_right = self.world.counts()
        return self.counters[0].update(raw_left), self.counters[1].update(raw_right)

    def command(self, t: float) -> None:
        """Send (and record) the current segment's command; robot units are integers on the wire."""
        seg = self.segments[self.index]
        left, right = seg.schedule.at(t - float(self.starts[self.index])) if seg.schedule else (0.0, 0.0)
        cmd_l, cmd_r = round(left), round(right)
        self.world.set_wheel_speeds(cmd_l * self.profile.speed_unit, cmd_r * self.profile.speed_unit)
        self.writer.command(t, cmd_l, cmd_r)


def _camera_frame(
    writer: Writer,
    world: World,
    config: LabConfig,
    rng: np.random.Generator,
    t: float,
    t_end: float,
    poses: bool,
    told: MarkerMount,
) -> None:
    """One camera frame: the tracker's pose with noise, stamped late by the camera's delay, or lost.

    The tracker maps the marker it sees to the axle with the mount it was `told`; where the
    marker really sits (`config.marker`) elsewhere, its pose is off the axle by the difference.
    """
    stamp = t + config.camera_delay
    if not poses or not 0 <= stamp < t_end:
        return
    if config.missing and rng.random() < config.missing:
        writer.pose(stamp, None, None, None, "missing")
        return
    x, y, theta = world.observe_pose(config.sigma_xy, config.sigma_theta)
    if config.marker is not None and config.marker.offsets != told.offsets:
        dx, dy, dyaw = tracked_point(world.pose()[2], config.marker, told)
        x, y, theta = x + dx, y + dy, theta + dyaw
    writer.pose(stamp, x, y, theta, "ok")


def _reference_frame(
    writer: Writer,
    world: World,
    config: LabConfig,
    rng: np.random.Generator,
    t: float,
    t_end: float,
    poses: bool,
    reference: ScanMatcher | PositionTracker,
) -> None:
    """One pose of a reference other than the camera (`simulation.references`), or a lost one."""
    if not poses or not 0 <= t < t_end:
        return
    pose = reference.observe(world.pose())  # a scan matcher chains every scan, a lost pose's too
    if config.missing and rng.random() < config.missing:
        writer.pose(t, None, None, None, "missing")
        return
    writer.pose(t, *pose, "ok")


def tracked_point(heading: float, true: MarkerMount, told: MarkerMount) -> tuple[float, float, float]:
    """Where a tracker told `told` puts the axle, minus where it is (floor frame), for the true mount.

    The LED midpoint is the axle plus R(heading) (forward, left) of the `true` mount, the LED
    direction the heading plus its yaw; the tracker turns the LED direction back by the yaw it was
    told and steps back from the midpoint by the offset it was told, along that heading.
    """
    c, s = math.cos(heading), math.sin(heading)
    reported = heading + true.yaw - told.yaw
    cr, sr = math.cos(reported), math.sin(reported)
    dx = c * true.forward - s * true.left - (cr * told.forward - sr * told.left)
    dy = s * true.forward + c * true.left - (sr * told.forward + cr * told.left)
    return dx, dy, true.yaw - told.yaw


def _add_speed_columns(path: Path, speeds: list[tuple[float, float]]) -> None:
    """Velocity sessions (docs/session-format.md): the writer has no speed columns, so they join after."""
    with open(path, encoding="utf-8", newline="") as fh:
        rows = list(csv.reader(fh))
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(",".join([*rows[0], "speed_left", "speed_right"]) + "\n")
        for row, (sl, sr) in zip(rows[1:], speeds, strict=True):
            fh.write(",".join([*row, f"{sl:.4f}", f"{sr:.4f}"]) + "\n")
    os.replace(tmp, path)
