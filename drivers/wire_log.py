"""A transcript of a serial line: every byte in both directions, with its time, replayable.

The first session on a real robot is the one that meets the firmware as it really is -- its
padding, its pauses, its noise. `KheperaII(wire_log=WireTranscript(...))` writes down what
crossed the cable, so that this session leaves a fixture behind: the test suite replays the
file against the driver (tests/wire_replay) and the driver must write the same bytes and make
the same decisions again.

One line per chunk, as the port delivered it, in a format a person can read and a test can
parse without a library::

    # labtool wire transcript 1
    0.000000 ! open /dev/ttyUSB0 9600 8N2 rtscts
    0.000214 > b'B\\n'
    0.031873 < b'b,5.01,5.00\\r\\n'

The time is seconds on the driver's clock since the transcript began; `>` is host to robot,
`<` robot to host (Python bytes literals, so CR, LF and noise bytes stay exact), `!` the port
itself (open, close, lost). Lines starting with `#` are comments.

Writing must never delay or break the exchange it records: a failed write (a full disk) stops
the transcript, counts what it could not keep, and says why in `error`.
"""

from __future__ import annotations

import ast
import contextlib
import os
import threading
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from drivers.clock import Clock, MonotonicClock

HEADER = "# labtool wire transcript 1"
SENT, RECEIVED, PORT = ">", "<", "!"


@dataclass(frozen=True)
class WireChunk:
    """One line of a transcript: `data` for `>` and `<`, `text` for a port event `!`."""

    t: float
    direction: str
    data: bytes = b""
    text: str = ""


class TranscriptError(ValueError):
    """A transcript line that is not one; the message names the line."""


class WireTranscript:
    """Callable as the driver's `wire_log(direction, data)`; writes one line per chunk to `fd`.

    `fd` is an open descriptor (the caller opens it, with the care its own rules ask: labtool
    creates it new and never through a link); it is written with one `os.write` per line, so a
    crash keeps every line before it.
    """

    def __init__(self, fd: int, *, clock: Clock | None = None, close_fd: bool = True) -> None:
        self._fd: int | None = fd
        self._clock: Clock = clock or MonotonicClock()
        self._t0 = self._clock.now()
        self._close_fd = close_fd
        self._lock = threading.Lock()
        self.lines = 0
        self.lost = 0  # chunks not written after a failure
        self.error: str | None = None
        self._put(HEADER)

    def use_clock(self, clock: Clock) -> None:
        """Time the lines from now on `clock` (the driver's), from zero."""
        with self._lock:
            self._clock = clock
            self._t0 = clock.now()

    def __call__(self, direction: str, data: bytes) -> None:
        if direction not in (SENT, RECEIVED):
            raise ValueError(f"direction must be {SENT!r} or {RECEIVED!r}")
        if data:
            self._put(f"{self._clock.now() - self._t0:.6f} {direction} {bytes(data)!r}")

    def port(self, event: str) -> None:
        """A port event (open, close, lost) on a line of its own."""
        self._put(f"{self._clock.now() - self._t0:.6f} {PORT} {' '.join(event.split())}")

    def _put(self, line: str) -> None:
        with self._lock:
            if self._fd is None:
                self.lost += 1
                return
            data = (line + "\n").encode("ascii", "backslashreplace")
            try:
                while data:
                    n = os.write(self._fd, data)
                    data = data[n:]
            except OSError as exc:
                self.error = f"the wire transcript stopped after {self.lines} lines: {exc.strerror or exc}"
                self.lost += 1
                self._release()
                return
            self.lines += 1

    def close(self) -> None:
        with self._lock:
            self._release()

    def _release(self) -> None:
        fd, self._fd = self._fd, None
        if fd is not None and self._close_fd:
            with contextlib.suppress(OSError):
                os.close(fd)


def parse_transcript(lines: Iterable[str], *, name: str = "transcript") -> list[WireChunk]:
    """The chunks of a transcript's lines, in order; `TranscriptError` names a bad line."""
    chunks: list[WireChunk] = []
    for number, raw in enumerate(lines, start=1):
        line = raw.rstrip("\r\n")
        if not line.strip() or line.startswith("#"):
            continue
        parts = line.split(" ", 2)
        if len(parts) != 3 or parts[1] not in (SENT, RECEIVED, PORT):
            raise TranscriptError(f"{name}, line {number}: expected 'TIME DIRECTION DATA', got {line[:60]!r}")
        try:
            t = float(parts[0])
        except ValueError:
            raise TranscriptError(f"{name}, line {number}: {parts[0]!r} is not a time") from None
        if chunks and t < chunks[-1].t:
            raise TranscriptError(f"{name}, line {number}: time goes backwards")
        if parts[1] == PORT:
            chunks.append(WireChunk(t, PORT, text=parts[2]))
            continue
        try:
            data = ast.literal_eval(parts[2])
        except (ValueError, SyntaxError):
            data = None
        if not isinstance(data, bytes):
            raise TranscriptError(f"{name}, line {number}: {parts[2][:40]!r} is not a bytes literal")
        chunks.append(WireChunk(t, parts[1], data=data))
    return chunks


def load_transcript(path: str | Path) -> list[WireChunk]:
    p = Path(path)
    return parse_transcript(p.read_text(encoding="ascii").splitlines(), name=str(p))
