"""The robot link's recovered faults, from the driver's callback to the engine's loop.

`KheperaII(on_link_event=...)` reports every fault it recovered from (a
timeout, a garbled or out-of-step line, a reconnect, a reset banner) from
inside the exchange that met it. The callback must neither block nor raise
there, so this log only stamps the event with the rig's clock and queues it;
the engine collects the queue after each robot call and emits the events to
its subscribers, where the session recorder writes them (kind `link`).
"""

from __future__ import annotations

import threading
from collections import deque

from drivers.clock import Clock


class LinkLog:
    """Callable as the driver's `on_link_event(kind, detail)`; `drain()` takes what has come since."""

    def __init__(self, clock: Clock, *, limit: int = 10_000) -> None:
        self._clock = clock
        self._events: deque[tuple[float, str, str]] = deque()
        self._limit = limit
        self._lock = threading.Lock()
        self.dropped = 0  # events beyond `limit` while nobody drained (a rig left open without a run)

    def __call__(self, kind: str, detail: str) -> None:
        with self._lock:
            if len(self._events) >= self._limit:
                self.dropped += 1
                return
            self._events.append((self._clock.now(), str(kind), str(detail)))

    def drain(self) -> list[tuple[float, str, str]]:
        """(clock time, kind, detail) of every event since the last drain, oldest first."""
        with self._lock:
            events = list(self._events)
            self._events.clear()
        return events
