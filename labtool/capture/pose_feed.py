"""Camera frames turned into poses, as the experiment engine consumes them.

The engine runs one loop on one clock. A live camera delivers frames on its
own schedule, so `ThreadedFeed` reads and tracks them in a background thread
and the engine collects the results between robot ticks. A simulated camera on
a `SimulatedClock` must not run ahead of the robot on its own, so
`SteppedFeed` renders each frame only when the engine's loop reaches its
capture time: the whole run then advances in one time order, as fast as the
CPU allows. Both expose `pump(until)`, which returns the tracked frames that
arrived before `until` and leaves the clock at `until`.
"""

from __future__ import annotations

import contextlib
import queue
import threading
from collections.abc import Callable
from typing import Any, Protocol

from drivers.clock import Clock
from labtool.errors import camera_failure
from labtool.vision.tracker import TrackResult


class FrameSource(Protocol):
    """Anything that yields (timestamp on the engine's clock, BGR frame), None at the end."""

    def read(self) -> tuple[float, Any] | None: ...

    def close(self) -> None: ...


class FrameTracker(Protocol):
    def update(self, t: float, frame: Any) -> TrackResult: ...


class PoseFeed(Protocol):
    ended: bool

    def pump(self, until: float) -> list[TrackResult]:
        """Tracked frames stamped up to `until`; returns with the clock at (or just past) `until`."""
        ...

    def close(self) -> None: ...


class ThreadedFeed:
    """Reads and tracks frames in a thread; for real cameras and anything on a real-time clock."""

    def __init__(
        self, source: FrameSource, tracker: FrameTracker, clock: Clock, *, poll: float = 0.004
    ) -> None:
        self._source = source
        self._tracker = tracker
        self._clock = clock
        self._poll = poll
        self._queue: queue.Queue[TrackResult] = queue.Queue()
        self._error: BaseException | None = None
        self._stop = threading.Event()
        self.ended = False
        self._thread = threading.Thread(target=self._run, name="camera-feed", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                item = self._source.read()
                if item is None:
                    break
                t, frame = item
                self._queue.put(self._tracker.update(t, frame))
        except Exception as exc:  # the camera driver's failure is reported on the engine's thread
            self._error = exc
        finally:
            self.ended = True

    def pump(self, until: float) -> list[TrackResult]:
        out: list[TrackResult] = []
        while True:
            with contextlib.suppress(queue.Empty):
                while True:
                    out.append(self._queue.get_nowait())
            if self._error is not None:
                raise camera_failure(self._error)
            remaining = until - self._clock.now()
            if remaining <= 0 or (self.ended and self._queue.empty()):
                if remaining > 0:
                    self._clock.sleep(remaining)
                return out
            self._clock.sleep(min(self._poll, remaining))

    def close(self) -> None:
        self._stop.set()
        with contextlib.suppress(Exception):
            self._source.close()
        self._thread.join(timeout=2.0)


class SteppedFeed:
    """Renders and tracks a simulated camera's frames in the engine's own time order.

    `next_capture()` of the source says when its next frame is exposed; a
    frame is read only once the loop has reached that time, so the camera
    never advances the shared simulated clock past a robot tick.
    """

    def __init__(self, source: Any, tracker: FrameTracker, clock: Clock) -> None:
        self._source = source
        self._tracker = tracker
        self._clock = clock
        self._next: Callable[[], float | None] = source.next_capture
        self.ended = False

    def pump(self, until: float) -> list[TrackResult]:
        out: list[TrackResult] = []
        while not self.ended:
            due = self._next()
            if due is None:
                self.ended = True
                break
            if due > until:
                break
            try:
                item = self._source.read()
            except Exception as exc:
                raise camera_failure(exc) from None
            if item is None:
                self.ended = True
                break
            t, frame = item
            out.append(self._tracker.update(t, frame))
        remaining = until - self._clock.now()
        if remaining > 0:
            self._clock.sleep(remaining)
        return out

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self._source.close()
