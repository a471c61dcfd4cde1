"""What the Run view shows, accumulated from `RunBatch` messages on the app's thread.

The model outlives the screen: the operator may look at another step while
the robot drives, and the Run view redraws from here when it comes back. A
replay fills the same model from a saved folder.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from labtool.planning.arena import Arena

if TYPE_CHECKING:  # the model itself is plain Python, testable without Textual
    from labtool.session.events import Notice, Progress
    from labtool.tui.messages import RunBatch


@dataclass
class PhaseSpan:
    name: str
    kind: str
    t0: float
    t1: float | None = None
    duration: float = 0.0


@dataclass
class RunModel:
    folder: Path | None = None
    replay: bool = False
    status: str = "idle"  # idle, starting, recording, replaying, complete, aborted, interrupted
    reason: str | None = None
    arena: Arena | None = None
    phases: list[PhaseSpan] = field(default_factory=list)
    camera_t: list[float] = field(default_factory=list)
    camera_x: list[float] = field(default_factory=list)
    camera_y: list[float] = field(default_factory=list)
    odometry: list[tuple[list[float], list[float]]] = field(default_factory=list)  # one (x, y) per phase
    estimates: list[tuple[float, float, float, float]] = field(default_factory=list)
    progress: Progress | None = None
    notices: list[Notice] = field(default_factory=list)

    @property
    def active(self) -> bool:
        return self.status in ("starting", "recording", "replaying")

    @property
    def phase(self) -> PhaseSpan | None:
        return self.phases[-1] if self.phases else None

    def apply(self, batch: RunBatch) -> list[Notice]:
        """Take in one batch; returns its notices (for the app to show)."""
        from labtool.session.events import PhaseEnded, PhaseStarted

        if self.status == "starting":
            self.status = "recording"
        for event in batch.phases:
            if isinstance(event, PhaseStarted):
                self.phases.append(
                    PhaseSpan(event.name, str(event.path.get("kind", "")), event.t, None, event.duration)
                )
                self.odometry.append(([], []))
            elif isinstance(event, PhaseEnded) and self.phases:
                self.phases[-1].t1 = event.t
        for t, x, y, _ in batch.camera:
            self.camera_t.append(t)
            self.camera_x.append(x)
            self.camera_y.append(y)
        if batch.odometry:
            if not self.odometry:
                self.odometry.append(([], []))
            xs, ys = self.odometry[-1]
            for _, x, y in batch.odometry:
                xs.append(x)
                ys.append(y)
        self.estimates.extend(batch.estimates)
        if batch.progress is not None:
            self.progress = batch.progress
        self.notices.extend(batch.notices)
        if batch.finished is not None:
            self.status = batch.finished.status
            self.reason = batch.finished.reason
        return list(batch.notices)
