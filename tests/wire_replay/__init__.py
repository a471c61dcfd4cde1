"""A serial port that replays a wire transcript (drivers/wire_log.py) to the real driver.

`url = serve(chunks, clock)` makes the transcript reachable as `replay://NAME`; then
`KheperaII(url, clock=clock)` talks to it as to the robot that was recorded: every byte the
driver writes must be the next byte the host wrote in the recording (`ReplayMismatch`
otherwise, naming the first difference), and the robot's bytes come back in their recorded
order, each as long after the chunk before it as it came then, on the injected clock (a
`SimulatedClock`: the replay takes no wall time, and the driver's deadlines see the robot's
recorded pauses). A port lost or a write blocked in the recording happens again at its place.

`replay(robot, port)` makes the calls the host made, read from the transcript's commands, so a
transcript of any session -- a `labtool run --log-wire` on a real robot -- is a test:
the driver must write the same bytes (barriers and resends included) and return the values
the robot sent.
"""

from __future__ import annotations

import itertools
import threading
from dataclasses import dataclass, field
from typing import Any

import serial

from drivers.clock import Clock
from drivers.wire_log import PORT, RECEIVED, SENT, WireChunk
from protocols.khepera import (
    Command,
    LineFramer,
    ReadAmbient,
    ReadCounters,
    ReadMotionStatus,
    ReadProximity,
    ReadSpeed,
    ReadVersion,
    SetCounters,
    SetLed,
    SetPositionPid,
    SetPositionTargets,
    SetProfile,
    SetSpeed,
    SetSpeedPid,
    parse_command,
)

_PACKAGE = "wire_replay"
_registry: dict[str, Transcript] = {}
_names = itertools.count(1)
_lock = threading.Lock()


class ReplayMismatch(AssertionError):
    """The driver did something the recorded host did not."""


@dataclass
class Transcript:
    """The recording and where the replay is in it (shared by every opening of the port)."""

    chunks: list[WireChunk]
    clock: Clock
    pos: int = 0
    partial: int = 0  # bytes of chunks[pos] already consumed
    anchor: tuple[float, float] = (0.0, 0.0)  # (recorded t, replay time) of the last chunk taken
    writes: list[bytes] = field(default_factory=list)

    @property
    def current(self) -> WireChunk | None:
        return self.chunks[self.pos] if self.pos < len(self.chunks) else None

    def take(self) -> WireChunk:
        chunk = self.chunks[self.pos]
        self.pos += 1
        self.partial = 0
        self.anchor = (chunk.t, self.clock.now())
        return chunk

    def due(self, chunk: WireChunk) -> float:
        recorded, replayed = self.anchor
        return replayed + max(0.0, chunk.t - recorded)

    def where(self) -> str:
        return f"transcript chunk {self.pos + 1} of {len(self.chunks)}"


def serve(chunks: list[WireChunk], clock: Clock) -> tuple[str, Transcript]:
    """The transcript as a `replay://NAME` port on `clock`; returns the URL and the replay's state."""
    if _PACKAGE not in serial.protocol_handler_packages:
        serial.protocol_handler_packages.append(_PACKAGE)
    state = Transcript(list(chunks), clock, anchor=(chunks[0].t if chunks else 0.0, clock.now()))
    with _lock:
        name = f"wire{next(_names)}"
        _registry[name] = state
    return f"replay://{name}", state


def lookup(url: str) -> Transcript:
    with _lock:
        state = _registry.get(url.removeprefix("replay://"))
    if state is None:
        raise serial.SerialException(f"no transcript is served as {url}")
    return state


# --------------------------------------------------------------------------- the host's calls


def _call(robot: Any, command: Command) -> Any:
    """The driver method that sends `command` first (its resends are the driver's own)."""
    if isinstance(command, SetSpeed):
        return robot.set_speed(command.left, command.right)
    if isinstance(command, ReadCounters):
        return robot.read_encoders()
    if isinstance(command, ReadVersion):
        return robot.version()
    if isinstance(command, SetCounters):
        return robot.set_counters(command.left, command.right)
    if isinstance(command, SetPositionTargets):
        return robot.set_position_targets(command.left, command.right)
    if isinstance(command, SetProfile):
        return robot.set_profile(command.max_left, command.acc_left, command.max_right, command.acc_right)
    if isinstance(command, ReadSpeed):
        return robot.read_speed()
    if isinstance(command, ReadMotionStatus):
        return robot.motion_status()
    if isinstance(command, ReadProximity):
        return robot.proximity()
    if isinstance(command, ReadAmbient):
        return robot.ambient_light()
    if isinstance(command, SetLed):
        return robot.set_leds(**{f"led{command.led}": bool(command.action)})
    if isinstance(command, SetSpeedPid):
        return robot.set_speed_pid(command.kp, command.ki, command.kd)
    if isinstance(command, SetPositionPid):
        return robot.set_position_pid(command.kp, command.ki, command.kd)
    raise ReplayMismatch(f"no driver call sends {command.text()!r}")


def _next_command(state: Transcript) -> tuple[Command | None, bool]:
    """The next command the recorded host sent, and whether it was the stop of a close(); the
    clock is moved on to when the host sent it (it was busy elsewhere, or idle, until then), so
    that what the robot sent meanwhile is waiting, as it was."""
    sent = [i for i in range(state.pos, len(state.chunks)) if state.chunks[i].direction == SENT]
    if not sent:
        return None, False
    first = sent[0]
    state.clock.sleep(state.due(state.chunks[first]) - state.clock.now())
    line = state.chunks[first].data
    # A command may be split over writes in theory; the driver writes one line at a time.
    command = parse_command(line.decode("ascii").rstrip("\r\n"))
    closes = next(
        (i for i in range(first, len(state.chunks)) if state.chunks[i].direction == PORT
         and state.chunks[i].text == "close"),
        None,
    )
    last_stop = closes is not None and sent[-1] < closes and len([i for i in sent if i < closes]) == 1
    return command, bool(last_stop and command == SetSpeed(0, 0))


def replay(robot: Any, state: Transcript) -> list[tuple[Command, Any]]:
    """Make the recorded host's calls on `robot` until the transcript ends; (command, result) each."""
    results: list[tuple[Command, Any]] = []
    while True:
        command, closing = _next_command(state)
        if command is None:
            break
        if closing:
            robot.close()
            results.append((command, None))
            break
        results.append((command, _call(robot, command)))
    return results


def robot_lines(chunks: list[WireChunk]) -> list[str]:
    """Every line the robot sent, framed as the driver frames them."""
    framer = LineFramer()
    return [str(item) for c in chunks if c.direction == RECEIVED for item in framer.feed(c.data)]
