"""Recording: the subscriber that writes a run's events into one session folder.

The engine emits; recording subscribes. `SessionRecorder` is given every
event of a run and writes it with `labtool.session.writer.Writer`: the start
(its manifest, and a `run_start` event), the phases with their paths, every
encoder, pose (with the LED pixels, so that a replay can re-map them through a
new calibration) and command row, the link faults, the final stop, and the
ending with its status, reason and summary.

`labtool run`, the app and the benchmarks describe a run the same way
(`session_manifest`: the robot and its nominal parameters, the camera, the
simulator's truth when there is one, which program wrote it) and keep the
camera calibration in use beside the data, so a replay needs nothing but the
folder. The folder is made when the recorder is opened, before the robot
moves: a session that says `recording` exists from the first moment, and an
`--out` that exists already is refused before anything is driven.

A write that fails (a full disk) raises `SessionWriteError` from the
subscriber; the engine then stops the robot and ends the run as `aborted`.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from labtool.errors import SessionWriteError
from labtool.kinematics.profiles import RobotProfile
from labtool.session.events import (
    CommandSent,
    EncoderSample,
    Event,
    Finished,
    LinkEvent,
    Notice,
    PhaseEnded,
    PhaseStarted,
    PoseSample,
    RobotStopped,
    RunStarted,
)
from labtool.session.writer import Writer

if TYPE_CHECKING:
    from labtool.capture.rig import Rig
    from labtool.capture.video import VideoRecorder

DEFAULT_ROOT = Path("sessions")
# Manifest keys the writer keeps itself; a start's manifest never overrides them.
_MANAGED = ("format", "version", "id", "created", "status", "phases", "reason", "summary")


def session_manifest(rig: Rig, profile: RobotProfile, *, component: str) -> dict[str, Any]:
    """The session's description for a run on `rig`; `component` names the front end ("run", "tui")."""
    manifest: dict[str, Any] = {
        "robot": {
            "model": profile.model,
            "ticks_per_rev": profile.ticks_per_rev,
            "nominal": profile.nominal.as_dict(),
            **rig.robot_info,
        },
        "camera": rig.camera_info,
        "software": {"name": "labtool", "component": component},
    }
    if (simulation := rig.simulation_manifest()) is not None:
        manifest["simulation"] = simulation
    return manifest


class SessionRecorder:
    """A subscriber that streams a run's events into one session folder.

    Subscribe it first, so that every other subscriber sees an event only once it is on
    disk (and a full disk stops the run before the app shows what was not kept).
    """

    def __init__(self, writer: Writer) -> None:
        self.writer = writer
        self.video: VideoRecorder | None = None  # the raw frames, when the run keeps them
        self.frame_times: Callable[[], str | None] | None = None  # whose clock stamped the frames

    @classmethod
    def open(
        cls,
        manifest: dict[str, Any],
        *,
        camera: dict[str, Any],
        path_kind: str,
        out: Path | None = None,
        root: Path = DEFAULT_ROOT,
    ) -> SessionRecorder:
        """A new session folder: `out` exactly, or `root/<UTC time>-<path_kind>`; camera.json beside it."""
        description = {k: v for k, v in manifest.items() if k != "robot"}
        robot = manifest["robot"]
        if out is not None:
            writer = Writer(out, session_id=out.name, robot=robot, manifest=description, pose_pixels=True)
        else:
            writer = Writer.create(root, path_kind, robot=robot, manifest=description, pose_pixels=True)
        try:
            writer.write_camera(camera)
        except SessionWriteError:
            with contextlib.suppress(SessionWriteError):
                writer.finish("aborted", reason="could not write camera.json")
            raise
        return cls(writer)

    @property
    def folder(self) -> Path:
        return self.writer.folder

    def abandon(self, reason: str) -> None:
        """End a session whose run never started (the set-up failed after the folder was made).

        Called while another failure is on its way out: a write that fails too is not allowed to
        replace it (the folder then reads as `interrupted`).
        """
        if not self.writer.finished:
            self._before_ending()
            with contextlib.suppress(SessionWriteError):
                self.writer.finish("aborted", reason=reason)

    def __call__(self, event: Event) -> None:
        w = self.writer
        if isinstance(event, EncoderSample):
            w.encoder(event.t, event.left, event.right, event.rtt)
        elif isinstance(event, PoseSample):
            if event.status == "ok":
                w.pose(event.t, event.x, event.y, event.theta, "ok", event.pixels)
            else:
                w.pose(event.t, None, None, None, event.status, event.pixels)
        elif isinstance(event, CommandSent):
            w.command(event.t, event.left, event.right)
        elif isinstance(event, PhaseStarted):
            extra = {"drive": event.drive, "command_mode": event.command_mode}
            w.begin_phase(event.name, event.t, event.path, **{k: v for k, v in extra.items() if v})
        elif isinstance(event, PhaseEnded):
            w.end_phase(event.t)
        elif isinstance(event, LinkEvent):
            w.event(event.t, "link", event=event.kind, detail=event.detail)
        elif isinstance(event, RobotStopped):
            w.event(event.t, "robot_stop")
        elif isinstance(event, Notice):
            w.event(event.t, event.level, message=event.message)
        elif isinstance(event, RunStarted):
            self._start(event)
        elif isinstance(event, Finished):
            self._finish(event)

    def _before_ending(self) -> None:
        """The video closed (its last rows of frames.csv written) and recorded, and whose clock
        stamped the frames, in the manifest the ending writes. A disk too full to take the
        manifest now still gets it from `finish`, which writes into the reserve."""
        keys: dict[str, Any] = {}
        if self.video is not None:
            keys["video"] = self.video.close()
        clock = self.frame_times() if self.frame_times is not None else None
        camera = self.writer.manifest.get("camera")
        if clock is not None and isinstance(camera, dict) and camera.get("frame_times") != clock:
            keys["camera"] = {**camera, "frame_times": clock}
        if keys:
            with contextlib.suppress(SessionWriteError):
                self.writer.update_manifest(**keys)

    def _start(self, event: RunStarted) -> None:
        w = self.writer
        w.event(event.t, "run_start", drive=event.drive, period=event.period)
        current = w.manifest
        changed: dict[str, Any] = {}
        for key, value in event.manifest.items():
            if key in _MANAGED:
                continue
            if isinstance(value, dict) and isinstance(current.get(key), dict):
                value = {**current[key], **value}
            if current.get(key) != value:
                changed[key] = value
        if changed:
            w.update_manifest(**changed)

    def _finish(self, event: Finished) -> None:
        """The ending is written even when the log line before it fails (the disk filled up)."""
        w = self.writer
        error: SessionWriteError | None = None
        if event.status == "aborted":
            try:
                w.event(event.t, "error" if event.failed else "operator_stop", message=event.reason or "")
            except (SessionWriteError, ValueError) as exc:
                error = exc if isinstance(exc, SessionWriteError) else None
        self._before_ending()
        try:
            w.finish(event.status, reason=event.reason, t=event.t, summary=event.summary)
        except SessionWriteError as exc:
            error = error or exc
        if error is not None:
            raise error
