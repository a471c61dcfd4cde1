"""From the engine's thread to the app's: events gathered into a few `RunBatch` messages per second.

The engine (or a replay) calls the bridge for every event on its own thread;
the bridge only appends to lists and, every `interval` seconds of wall time
or at a phase boundary, posts what it gathered as one message. Posting is
non-blocking (Textual's `post_message` is thread-safe), so a busy screen never
slows the robot's loop -- unlike `call_from_thread`, which would wait for the
screen to take each call.

The nominal odometry of the live plot is dead-reckoned here, restarted at the
camera pose at the start of each phase, so that the plot shows how far the
uncalibrated parameters drift from what the camera sees.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from labtool.kinematics.odometry import increments, integrate, wheel_angles
from labtool.kinematics.params import Params
from labtool.kinematics.profiles import RobotProfile
from labtool.session.events import (
    EncoderSample,
    Event,
    Finished,
    Notice,
    PhaseEnded,
    PhaseStarted,
    PoseSample,
    Progress,
)
from labtool.tui.messages import RunBatch


class LiveEstimator(Protocol):
    """Anything that follows the engine's events and can say its current estimate (or None)."""

    def __call__(self, event: Event) -> None: ...

    def current(self) -> Params | None: ...


class LiveRls:
    """The recursive estimator of `labtool.estimation.methods.rls` on the identification phase (Fig. 4).

    Only the identification phase is fed, as the batch estimators use only
    it: the validation path must stay data the estimate never saw.
    """

    def __init__(self, profile: RobotProfile, phase: str = "identification") -> None:
        from labtool.estimation.methods.rls import (
            RecursiveEstimator,
        )  # scipy: not at start-up (bench/tui_startup.py)

        self.rls = RecursiveEstimator(
            ticks_per_rev=profile.ticks_per_rev, nominal=profile.nominal, keep_history=False
        )
        self._phase = phase
        self._feeding = False

    def __call__(self, event: Event) -> None:
        if isinstance(event, PhaseStarted):
            self._feeding = event.name == self._phase
        elif isinstance(event, PhaseEnded):
            if self._feeding:
                self.rls.flush()  # the phase's last increments, which waited for their instruments
            self._feeding = False
        elif not self._feeding:
            return
        elif isinstance(event, EncoderSample):
            self.rls.add_encoder(event.t, event.left, event.right)
        elif isinstance(event, PoseSample):
            self.rls.add_pose(event.t, event.x, event.y, event.theta, ok=event.status == "ok")

    def current(self) -> Params | None:
        """The latest estimate once the recursion has enough increments to report one."""
        snapshot = self.rls.current
        return None if snapshot is None else snapshot.params


class EngineBridge:
    def __init__(
        self,
        post: Callable[[RunBatch], Any],
        profile: RobotProfile,
        *,
        interval: float = 0.25,
        live: LiveEstimator | None = None,
        wall: Callable[[], float] = time.monotonic,
    ) -> None:
        self._post = post
        self._profile = profile
        self._interval = interval
        self._live = live
        self._wall = wall
        self._lock = threading.Lock()
        self._batch = RunBatch()
        self._last_post = -math.inf
        self._last_pose: tuple[float, float, float] | None = None
        self._odo: tuple[float, float, float] | None = None  # nominal dead reckoning (x, y, theta)
        self._counts: tuple[int, int] | None = None
        self._in_phase = False

    def __call__(self, event: Event) -> None:
        if self._live is not None:
            self._live(event)
        urgent = False
        with self._lock:
            batch = self._batch
            if isinstance(event, PoseSample):
                if event.status == "ok":
                    self._last_pose = (event.x, event.y, event.theta)
                    batch.camera.append((event.t, event.x, event.y, event.theta))
                    if self._odo is None and self._in_phase:
                        self._odo = self._last_pose
            elif isinstance(event, EncoderSample):
                self._odometry(event, batch)
            elif isinstance(event, Progress):
                batch.progress = event
                if self._live is not None and (p := self._live.current()) is not None:
                    batch.estimates.append((event.t, p.r_right, p.r_left, p.wheelbase))
            elif isinstance(event, PhaseStarted):
                batch.phases.append(event)
                self._odo = self._last_pose  # odometry restarts where the camera sees the robot
                self._in_phase = True
                urgent = True
            elif isinstance(event, PhaseEnded):
                batch.phases.append(event)
                self._odo = None
                self._in_phase = False
                urgent = True
            elif isinstance(event, Notice):
                batch.notices.append(event)
                urgent = True
            elif isinstance(event, Finished):
                batch.finished = event
                urgent = True
        if urgent or self._wall() - self._last_post >= self._interval:
            self.flush()

    def flush(self) -> None:
        with self._lock:
            batch, self._batch = self._batch, RunBatch()
            self._last_post = self._wall()
        if batch.has_news:
            self._post(batch)

    def _odometry(self, event: EncoderSample, batch: RunBatch) -> None:
        counts = (event.left, event.right)
        previous, self._counts = self._counts, counts
        if previous is None or self._odo is None:
            return
        ticks = self._profile.ticks_per_rev
        ds, dtheta = increments(
            theta_right=wheel_angles(np.array([previous[1], counts[1]]), ticks),
            theta_left=wheel_angles(np.array([previous[0], counts[0]]), ticks),
            params=self._profile.nominal,
        )
        x, y, theta = integrate(ds, dtheta, self._odo)
        self._odo = (float(x[-1]), float(y[-1]), float(theta[-1]))
        batch.odometry.append((event.t, self._odo[0], self._odo[1]))
