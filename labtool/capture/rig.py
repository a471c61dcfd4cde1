"""The lab rig -- a robot and a camera -- assembled from what the operator names.

`labtool run`, the TUI and the benchmarks all start an experiment from two
words: the robot (`mock`, a device path, or any pyserial URL) and the camera
(`sim`, a V4L2 index or path, a video file, an image folder), with the few
settings of a `RigSpec`. This module turns them into a connected `Robot`, a
`PoseFeed`, the camera calibration and the arena, on one clock, and a
`LinkLog` that keeps the robot link's recovered faults for the session. The
simulated lab is the real code path with simulated devices at its ends: the
real `KheperaII` driver talks to the simulated robot (in-process `sim://` in
fast mode, a pseudo-terminal in real time) and the real tracker follows the
LEDs in rendered frames.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from drivers.camera import open_source
from drivers.clock import Clock, MonotonicClock, SimulatedClock
from drivers.khepera import KheperaII
from drivers.robot import RobotLinkError
from drivers.sim.camera import LedMarker, SimCamera
from drivers.sim.geometry import PinholeCamera
from drivers.sim.khepera import SimulatedKhepera
from drivers.sim.tags import PrintedTag, TagMarker
from drivers.sim.world import World, WorldParams
from drivers.wire_log import WireTranscript
from labtool.capture.link_log import LinkLog
from labtool.capture.pose_feed import PoseFeed, SteppedFeed, ThreadedFeed
from labtool.capture.video import FrameTap
from labtool.errors import BadInput, device_errors
from labtool.kinematics.marker import MarkerMount
from labtool.kinematics.params import Params
from labtool.kinematics.profiles import RobotProfile
from labtool.planning.arena import Arena
from labtool.simulation.core import DEFAULT_TRUE
from labtool.vision.camera_model import CameraModel
from labtool.vision.trackers import geometry_of, marker_record, tracker_for


@dataclass
class SimulatedLab:
    """The simulated end of the rig: tests and benchmarks read its ground truth."""

    world: World
    robot: SimulatedKhepera
    camera: SimCamera | None
    truth: Params
    seed: int | None
    server: Any = None  # PtyServer in real time
    marker: MarkerMount | None = None  # where the marker really sits on the simulated robot

    def close(self) -> None:
        if self.server is not None:
            with contextlib.suppress(Exception):
                self.server.stop()


@dataclass
class Rig:
    robot: KheperaII
    feed: PoseFeed
    camera: CameraModel
    arena: Arena
    clock: Clock
    fast: bool
    robot_info: dict[str, Any]
    camera_info: dict[str, Any]
    link: LinkLog
    sim: SimulatedLab | None = None
    wire: WireTranscript | None = None  # the robot link's transcript (--log-wire)
    tap: FrameTap | None = None  # where the raw frames can be seen before they are tracked (video)
    source: Any = None  # the camera's frame source
    _closed: bool = field(default=False, repr=False)

    def frame_times(self) -> str | None:
        """Whose clock stamps the frames: `device` (the driver's buffer time, e.g. V4L2's),
        `host` (when this computer received them), `file` (a video's frames.csv, or its index
        over its rate), `simulated` (the simulated camera's exposure time); None before a live
        camera's first frame has told."""
        if self.sim is not None:
            return "simulated"
        return getattr(self.source, "frame_clock", None)

    def close(self) -> None:
        """Stop the robot and release everything; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        with contextlib.suppress(Exception):
            self.feed.close()
        with contextlib.suppress(RobotLinkError, OSError):
            self.robot.close()
        if self.wire is not None:
            self.wire.close()  # after the robot's last stop, which the transcript keeps
        if self.sim is not None:
            self.sim.close()

    def simulation_manifest(self) -> dict[str, Any] | None:
        if self.sim is None:
            return None
        out = {"true": self.sim.truth.as_dict(), "seed": self.sim.seed, "source": "labtool run --robot mock"}
        if self.sim.marker is not None:
            out["marker"] = self.sim.marker.record()
        return out


def sim_pinhole(size: tuple[int, int] = (1024, 768)) -> PinholeCamera:
    """The simulated overhead camera: 2 m up, a 1.9 m x 1.4 m floor view, k1 = -0.2.

    The figures are those of docs/background/vision.md.
    """
    f = 1100.0 * size[0] / 1024.0
    return PinholeCamera.overhead(
        image_size=size, f=f, k1=-0.2, height=2.0, roll=0.01, pitch=-0.015, yaw=0.02
    )


def camera_model_of(pinhole: PinholeCamera, marker_height: float) -> CameraModel:
    """What a perfect calibration of the simulated camera would give."""
    return CameraModel(
        image_size=pinhole.image_size,
        K=pinhole.K,
        dist=pinhole.dist,
        model="full",
        R=pinhole.R,
        t=pinhole.t,
        marker_height=marker_height,
        rms_px=0.0,
        floor_error_m=0.0,
    )


@dataclass(frozen=True)
class RigSpec:
    """What the operator names to assemble a rig (`labtool run`'s options, the app's choices).

    `true`, `slip` and `fault_rate` shape the simulated robot, `image_size` and `fps` the
    simulated camera; `calibration` is required for a real camera and, for the simulated one,
    replaces its true model (so that a calibration's errors reach the estimates). `marker` is
    the marker as measured on the robot, which the tracker uses (None: the profile's);
    `true_marker` is where it really sits on the simulated robot (None: where `marker` says).
    `marker_height` is the marker's plane the tracker maps to (None: the calibration's, or the
    simulated marker's). `rtscts` turns on the serial line's hardware flow control (the K-Team
    radio base needs it); `log_wire` is a new file that receives the link's transcript
    (drivers/wire_log.py).
    """

    robot: str = "mock"
    camera: str = "sim"
    realtime: bool = False
    seed: int | None = None
    true: Params | None = None
    slip: float = 0.0
    fault_rate: float = 0.0
    baud: int = 38400
    rtscts: bool = False
    log_wire: Path | None = None
    calibration: Path | None = None
    marker: MarkerMount | None = None
    true_marker: MarkerMount | None = None
    marker_height: float | None = None
    image_size: tuple[int, int] = (1024, 768)
    fps: float = 20.0


def no_driver(profile: RobotProfile) -> str:
    """Why a real robot cannot be driven with `profile` (its driver is "none"), in one sentence."""
    return (
        f"labtool has no driver for the {profile.name} ({profile.source or profile.model} says driver = "
        '"none"): it serves simulate, estimate and imported data; a real robot needs a profile whose '
        "driver labtool has (khepera2)"
    )


def open_rig(spec: RigSpec, profile: RobotProfile) -> Rig:
    """Connect the robot and the camera the operator named; raises a `LabtoolError` that says what to fix."""
    if spec.robot != "mock" and not profile.has_driver:
        raise BadInput(no_driver(profile))
    if spec.camera == "sim" and spec.robot != "mock":
        raise BadInput("--camera sim renders the simulated robot: use it with --robot mock")
    if spec.robot == "mock" and spec.camera != "sim":
        raise BadInput("a real camera cannot see the simulated robot: use --camera sim with --robot mock")
    marker = spec.marker or profile.marker
    if spec.robot == "mock" and profile.driver != "khepera2":
        raise BadInput(
            f"the mock robot is a simulated Khepera II and cannot stand in for the {profile.name}: "
            "'labtool simulate --profile' simulates any profile"
        )
    wire = open_wire_log(spec.log_wire)
    try:
        rig = _open(spec, profile, marker, wire)
    except BaseException:
        if wire is not None:
            wire.close()
        raise
    rig.wire = wire
    if wire is not None:
        rig.robot_info["wire_log"] = str(spec.log_wire)
    return rig


def open_wire_log(path: Path | None) -> WireTranscript | None:
    """The transcript file, created new: an existing file (an earlier session's fixture) or a link
    in its place is refused, never overwritten or followed."""
    if path is None:
        return None
    from labtool.files.writing import create_new

    try:
        fd = create_new(path)
    except FileExistsError:
        raise BadInput(
            f"--log-wire {path} exists: give a new file name (an old transcript is kept)"
        ) from None
    except OSError as exc:
        raise BadInput(
            f"--log-wire {path}: cannot create it ({exc.strerror or exc}); check the folder"
        ) from None
    return WireTranscript(fd)


def _open(spec: RigSpec, profile: RobotProfile, marker: MarkerMount, wire: WireTranscript | None) -> Rig:
    if spec.robot == "mock":
        return _simulated_rig(
            profile,
            realtime=spec.realtime,
            seed=spec.seed,
            true=spec.true or DEFAULT_TRUE,
            slip=spec.slip,
            fault_rate=spec.fault_rate,
            baud=spec.baud,
            image_size=spec.image_size,
            fps=spec.fps,
            calibration=spec.calibration,
            marker=marker,
            true_marker=spec.true_marker or marker,
            marker_height=spec.marker_height,
            rtscts=spec.rtscts,
            wire=wire,
        )
    return _real_rig(
        spec.robot,
        spec.camera,
        profile,
        baud=spec.baud,
        calibration=spec.calibration,
        marker=marker,
        marker_height=spec.marker_height,
        rtscts=spec.rtscts,
        wire=wire,
    )


def _simulated_rig(
    profile: RobotProfile,
    *,
    realtime: bool,
    seed: int | None,
    true: Params,
    slip: float,
    fault_rate: float,
    baud: int,
    image_size: tuple[int, int],
    fps: float,
    calibration: Path | None = None,
    marker: MarkerMount | None = None,
    true_marker: MarkerMount | None = None,
    marker_height: float | None = None,
    rtscts: bool = False,
    wire: WireTranscript | None = None,
) -> Rig:
    """The simulated lab. The tracker maps pixels with the camera's true model, or with
    `calibration` when one is given: then a calibration's errors reach the estimates, as in a lab.
    The tracker is told `marker`; the simulated robot carries `true_marker`.
    """
    from drivers.sim.khepera import LinkModel

    marker = marker or MarkerMount()
    true_marker = true_marker or marker
    led = sim_marker(true_marker)
    pinhole = sim_pinhole(image_size)
    model = camera_model_of(pinhole, led.led_height) if calibration is None else _calibrated(calibration)
    if model.image_size != pinhole.image_size:
        raise BadInput(
            f"{calibration} is for {model.image_size[0]}x{model.image_size[1]} images, the simulated "
            f"camera renders {pinhole.image_size[0]}x{pinhole.image_size[1]}: calibrate at that size "
            "or give --image-size"
        )
    clock: Clock = MonotonicClock() if realtime else SimulatedClock()
    world = World(
        WorldParams(
            r_right=true.r_right,
            r_left=true.r_left,
            wheelbase=true.wheelbase,
            ticks_per_rev=profile.ticks_per_rev,
            slip=slip,
        ),
        seed=seed,
        t0=clock.now(),
    )
    sim_robot = SimulatedKhepera(
        world, clock=clock, link=LinkModel(baud=baud), seed=seed, fault_rate=fault_rate
    )
    server = None
    if realtime:
        from drivers.sim.khepera_servers import PtyServer

        server = PtyServer(sim_robot)
        server.start()
        url = server.path
    else:
        from drivers.sim.protocol_sim import attach

        url = attach(sim_robot)
    sim_cam = SimCamera(
        pinhole, sim_robot.pose_at, led, floor_tags=distractor_tags(led), clock=clock, fps=fps,
        t0=clock.now(), seed=seed,
    )
    lab = SimulatedLab(world, sim_robot, sim_cam, true, seed, server, true_marker)
    try:
        driver, link = _connect(url, baud, clock, profile, rtscts, wire)
    except BaseException:
        lab.close()
        raise
    height = marker_height if marker_height is not None else led.led_height
    geometry = geometry_of(marker, height=height)
    tap = FrameTap(tracker_for(model, geometry))
    feed: PoseFeed = ThreadedFeed(sim_cam, tap, clock) if realtime else SteppedFeed(sim_cam, tap, clock)
    return Rig(
        robot=driver,
        feed=feed,
        camera=model,
        arena=Arena.from_camera(model, led.led_height),
        clock=clock,
        fast=not realtime,
        robot_info={"port": url, "simulated": True, "baud": baud, **({"rtscts": True} if rtscts else {})},
        link=link,
        camera_info={
            "source": "sim",
            "fps": fps,
            "image_size": list(image_size),
            "simulated": True,
            "calibration": str(calibration)
            if calibration is not None
            else "true model of the simulated camera",
            "marker": marker_record(geometry, height),
            "frame_times": "simulated",
        },
        sim=lab,
        tap=tap,
        source=sim_cam,
    )


def sim_marker(mount: MarkerMount) -> LedMarker | TagMarker:
    """What the simulated robot carries: the LED turret, or the tag, mounted as `mount` says."""
    if mount.tag is not None:
        tag = mount.tag
        return TagMarker(tag.dictionary, tag.id, tag.size, axle_offset=mount.axle_offset, yaw=mount.yaw)
    return LedMarker(separation=mount.separation, axle_offset=mount.axle_offset, yaw=mount.yaw)


def distractor_tags(marker: LedMarker | TagMarker) -> list[PrintedTag]:
    """A still tag of the robot's family lying on the simulated floor, in view: another id, which the
    tracker must ignore (as a lab's floor often has one: a second robot's, a calibration mark)."""
    if not isinstance(marker, TagMarker):
        return []
    other = 1 if marker.tag_id == 0 else 0
    return [PrintedTag(marker.dictionary, other, marker.size, x=-0.55, y=0.4, heading=0.5)]


def _calibrated(calibration: Path) -> CameraModel:
    model = CameraModel.load(calibration)
    if not model.has_floor:
        raise BadInput(f"{calibration} has no floor calibration yet: run 'labtool camera floor' first")
    return model


def _real_rig(
    robot: str,
    camera: str,
    profile: RobotProfile,
    *,
    baud: int,
    calibration: Path | None,
    marker: MarkerMount,
    marker_height: float | None = None,
    rtscts: bool = False,
    wire: WireTranscript | None = None,
) -> Rig:
    if calibration is None:
        raise BadInput(
            "a real camera needs its calibration: give --calibration camera.json "
            "(made by 'labtool camera calibrate' and 'labtool camera floor')"
        )
    model = _calibrated(calibration)
    geometry = geometry_of(marker, marker_height)
    tracker = tracker_for(model, geometry)
    tap = FrameTap(tracker)
    clock = MonotonicClock()
    driver, link = _connect(robot, baud, clock, profile, rtscts, wire)
    try:
        with device_errors():
            source = open_source(camera, clock=clock)
    except BaseException:
        with contextlib.suppress(Exception):
            driver.close()
        raise
    height = tracker.height
    return Rig(
        robot=driver,
        feed=ThreadedFeed(source, tap, clock),
        camera=model,
        arena=Arena.from_camera(model, height),
        clock=clock,
        fast=False,
        robot_info={"port": robot, "baud": baud, **({"rtscts": True} if rtscts else {})},
        link=link,
        camera_info={
            "source": camera,
            "calibration": str(calibration),
            "marker": marker_record(geometry, height),
            "fps": getattr(source, "fps", None),
        },
        tap=tap,
        source=source,
    )


@dataclass(frozen=True)
class RobotProbe:
    """What a real robot said before a run: its firmware, and whether it takes position targets."""

    firmware: str
    position_targets: bool

    @property
    def drive(self) -> str:
        """The drive mode to use by default: `horizon` (the robot stops by itself if the host dies)
        when the firmware takes C targets, else `speed`."""
        return "horizon" if self.position_targets else "speed"


def _connect(
    url: str, baud: int, clock: Clock, profile: RobotProfile, rtscts: bool, wire: WireTranscript | None
) -> tuple[KheperaII, LinkLog]:
    """The robot's driver on `url` (a port, or the simulated robot's), with its link events logged on
    the rig's clock: the one connection of a real rig and a simulated one."""
    link = LinkLog(clock)
    with device_errors():
        driver = KheperaII(
            url,
            baud=baud,
            clock=clock,
            ticks_per_rev=profile.ticks_per_rev,
            on_link_event=link,
            rtscts=rtscts,
            wire_log=_on_clock(wire, clock),
        )
    return driver, link


def _on_clock(wire: WireTranscript | None, clock: Clock) -> WireTranscript | None:
    """The transcript timed on the rig's clock (a simulated run's transcript is in simulated time)."""
    if wire is not None:
        wire.use_clock(clock)
    return wire


def probe_robot(port: str, *, baud: int, profile: RobotProfile, rtscts: bool = False) -> RobotProbe:
    """Open the robot's port, read its firmware and try one C target where the wheels already are.

    A target at the current counts moves nothing (and stops a robot a crashed host left driving);
    a firmware without C answers `Command not found`. The port is closed again (D,0,0 first), so
    that the run opens it afresh. Raises `RobotFailure` naming the port when it cannot be opened.
    """
    from drivers.robot import RobotRejected

    with (
        device_errors(),
        KheperaII(port, baud=baud, ticks_per_rev=profile.ticks_per_rev, rtscts=rtscts) as robot,
    ):
        firmware = robot.version()
        reading = robot.read_encoders()
        try:
            robot.set_position_targets(reading.left, reading.right)
        except RobotRejected:
            return RobotProbe(firmware, position_targets=False)
        return RobotProbe(firmware, position_targets=True)
