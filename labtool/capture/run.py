"""The one run facade: rig, session recorder, engine and finalisation, for every caller.

`labtool run`, the app, the benchmarks and the tests all run an experiment
the same way, from one `RunRequest` (what to drive, on which rig, with which
engine options, where to save it): open the rig, open the session folder,
subscribe the recorder first and the caller's subscribers after it, run the
engine, and close the rig whatever happens. A front end that leaves an option
out gets the engine's default, never a second copy of the wiring that forgot it.

    with LabRun(request) as lab:
        lab.subscribe(printer)
        outcome = lab.run()

or, in one call, `run_session(request, subscribers=[...], on_start=...)`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from labtool.capture.engine import Experiment, RunConfig, RunOptions, RunOutcome, unexpected_reason
from labtool.capture.recording import DEFAULT_ROOT, SessionRecorder, session_manifest
from labtool.capture.rig import Rig, RigSpec, open_rig
from labtool.capture.video import VideoRecorder
from labtool.errors import BadInput, LabtoolError
from labtool.kinematics.profiles import RobotProfile
from labtool.planning.arena import Arena
from labtool.planning.choice import PhasePlan
from labtool.session.events import Subscriber


@dataclass(frozen=True)
class RunRequest:
    """One run, as every front end describes it.

    `component` names the front end in the manifest ("run", "tui", "bench", "test");
    the session goes to `out` exactly, or to `root/<UTC time>-<path_kind>`. `arena`
    replaces the camera's view as the area the robot must stay in (tests use it).
    `record_video` keeps the raw frames beside the session (`labtool.capture.video`): a codec
    name or "auto"; `video` holds the recorder's own settings (its queue, its disk budget).
    """

    plans: Sequence[PhasePlan]
    profile: RobotProfile
    rig: RigSpec = field(default_factory=RigSpec)
    options: RunOptions = field(default_factory=RunOptions)
    path_kind: str = "generic"
    component: str = "run"
    out: Path | None = None
    root: Path = DEFAULT_ROOT
    arena: Arena | None = None
    record_video: str | None = None
    video: dict[str, Any] = field(default_factory=dict)


class LabRun:
    """An opened run: the rig is connected, the session folder exists, nothing has moved yet.

    `run()` drives it (once) and closes the rig; leaving the `with` block without running
    ends the session as `aborted` and closes the rig too.
    """

    def __init__(self, request: RunRequest) -> None:
        self.request = request
        config = RunConfig(phases=request.plans, arena=request.arena, options=request.options)
        self.rig: Rig = open_rig(request.rig, request.profile)
        self._ran = False
        try:
            manifest = session_manifest(self.rig, request.profile, component=request.component)
            self.recorder = SessionRecorder.open(
                manifest,
                camera=self.rig.camera.to_dict(),
                path_kind=request.path_kind,
                out=request.out,
                root=request.root,
            )
        except BaseException:
            self.rig.close()
            raise
        try:
            if config.arena is None:
                config = RunConfig(phases=config.phases, arena=self.rig.arena, options=config.options)
            self.experiment = Experiment(
                self.rig.robot,
                self.rig.feed,
                config,
                clock=self.rig.clock,
                profile=request.profile,
                manifest=manifest,
                folder=self.recorder.folder,
                link=self.rig.link,
            )
            self.experiment.subscribe(self.recorder)  # first: the others see what is on disk
            self.recorder.frame_times = self.rig.frame_times
            if request.record_video is not None:
                self._record_video(request)
        except BaseException as exc:
            self.close(exc)
            raise

    def _record_video(self, request: RunRequest) -> None:
        if self.rig.tap is None:
            raise BadInput("this camera's frames cannot be recorded")
        writer = self.recorder.writer
        video = VideoRecorder(
            self.recorder.folder,
            frame_row=writer.frame,
            origin=lambda: self.experiment.origin,
            fps=float(self.rig.camera_info.get("fps") or 20.0),
            codec=request.record_video or "auto",
            event=writer.event,
            **request.video,
        )
        self.recorder.video = video
        self.rig.tap.sink = video

    @property
    def folder(self) -> Path:
        return self.recorder.folder

    def subscribe(self, callback: Subscriber) -> None:
        self.experiment.subscribe(callback)

    def request_stop(
        self, reason: str = "stopped by the operator", error: LabtoolError | None = None
    ) -> None:
        """Thread- and signal-safe, also before `run()`: the run then stops at its first tick."""
        self.experiment.request_stop(reason, error)

    def run(self) -> RunOutcome:
        """Blocks for the whole run; the robot is stopped and the session finalised however it ends."""
        if self._ran:
            raise RuntimeError("a LabRun runs once")
        self._ran = True
        try:
            return self.experiment.run()
        finally:
            self.rig.close()

    def close(self, exc: BaseException | None = None) -> None:
        """Close the rig; a session whose run never started is ended `aborted` (with `exc` as reason)."""
        try:
            if not self._ran:
                self._ran = True
                reason = "the run was cancelled before the robot moved"
                if exc is not None:
                    reason = str(exc) if isinstance(exc, LabtoolError) else unexpected_reason(exc)
                self.recorder.abandon(reason)
        finally:
            self.rig.close()

    def __enter__(self) -> LabRun:
        return self

    def __exit__(self, exc_type: Any, exc: BaseException | None, tb: Any) -> None:
        self.close(exc)


def run_session(
    request: RunRequest,
    *,
    subscribers: Sequence[Subscriber] = (),
    on_start: Callable[[LabRun], None] | None = None,
) -> RunOutcome:
    """Run `request` to its end. `on_start(lab)` is called once the session folder exists and before
    the robot moves, so that a caller can hand `lab.request_stop` to the operator's stop key."""
    with LabRun(request) as lab:
        for subscriber in subscribers:
            lab.subscribe(subscriber)
        if on_start is not None:
            on_start(lab)
        return lab.run()
