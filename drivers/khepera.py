"""The K-Team Khepera II over a serial line: the driver labtool uses in the lab and in every test.

The port is opened with `serial.serial_for_url`, so a device path
(`/dev/ttyUSB0`), `socket://127.0.0.1:PORT` (the simulated robot over TCP) and
`sim://NAME` (the simulated robot in-process) all run this same code.

Every decision about the link -- which line answers which command, when to
drain, when to send the barrier and resend, when to give up, what a reset
banner means -- is made by the sans-I/O state machine
`protocols.khepera_link.KheperaLink` (rules in its docstring and in
docs/khepera.md). This class is its I/O: it owns the serial port, the lock that
keeps one command in flight, the clock that turns the machine's waits into
deadlines (the reply timeout plus the wire time at the baud rate; the quiet
time of a drain, bounded by `max_drain`), the reopening of a port that failed,
the unwrapping of the 32-bit counters, and the sentences the operator reads
(`RobotLinkError` subclasses, drivers/robot.py). `close()` and the context
manager's exit always try to stop the robot first.
"""

from __future__ import annotations

import contextlib
import errno
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, TypeVar

import serial

from drivers.clock import Clock, MonotonicClock
from drivers.counters import Int32Unwrapper
from drivers.robot import (
    EncoderReading,
    RobotDisconnected,
    RobotGarbled,
    RobotLinkError,
    RobotPortError,
    RobotRejected,
    RobotReset,
    RobotTimeout,
)
from protocols.khepera import (
    BAUD_RATES,
    MAX_SPEED_UNITS,
    Ambient,
    Command,
    Counters,
    LedAction,
    MotionStatus,
    Proximity,
    ReadAmbient,
    ReadCounters,
    ReadMotionStatus,
    ReadProximity,
    ReadSpeed,
    ReadVersion,
    Reply,
    SetCounters,
    SetLed,
    SetPositionPid,
    SetPositionTargets,
    SetProfile,
    SetSpeed,
    SetSpeedPid,
    Version,
    WheelSpeeds,
    wire_time,
)
from protocols.khepera_link import (
    NEED_DATA,
    AwaitQuiet,
    ExchangeFailed,
    FaultKind,
    KheperaLink,
    LinkFault,
    ReplyReceived,
    ResetSeen,
    Retry,
    Transmit,
)

DEFAULT_BAUD = 38400
DEFAULT_TICKS_PER_REV = 600
# One speed unit is one pulse per 10 ms.
PULSES_PER_S_PER_UNIT = 100.0
# Longest reply we expect, for the wire-time part of a deadline.
_LONGEST_REPLY = 64

R = TypeVar("R", bound=Reply)


@dataclass
class LinkStats:
    """Counts of what happened on the link, for the benchmark and the session's event log."""

    exchanges: int = 0  # commands that got their reply
    retries: int = 0  # resends after a failed try
    resyncs: int = 0  # barriers sent (a reply to an earlier write might still have come)
    timeouts: int = 0
    garbled: int = 0  # lines that are no reply: noise, wrong baud, over-long, malformed
    out_of_step: int = 0  # well-formed replies to another command
    rejected: int = 0  # Command not found / z, errors
    stray: int = 0  # unsolicited lines found before a command was sent
    reconnects: int = 0
    resets: int = 0
    failures: int = 0  # exchanges that ended in a RobotLinkError


class _PortLost(Exception):
    """Internal: the serial port raised an I/O error (unplugged adapter, closed socket)."""

    def __init__(self, cause: BaseException) -> None:
        super().__init__(str(cause))
        self.cause = cause


class _WriteBlocked(Exception):
    """Internal: the write timed out (output blocked): as good as no answer."""


LinkEventHandler = Callable[[str, str], None]


class WireLog(Protocol):
    """Where the bytes of the line go as they cross it (`drivers.wire_log.WireTranscript`)."""

    def __call__(self, direction: str, data: bytes) -> None: ...

    def port(self, event: str) -> None: ...

# The state machine's fault kinds counted in LinkStats (and reported under the same names).
_FAULT_COUNTERS = {
    FaultKind.TIMEOUT: "timeouts",
    FaultKind.GARBLED: "garbled",
    FaultKind.OUT_OF_STEP: "out_of_step",
    FaultKind.REJECTED: "rejected",
    FaultKind.STRAY: "stray",
}


class KheperaII:
    """A Khepera II on a serial port, TCP socket or simulator URL.

    Opening flushes whatever the robot printed (its reset banner), then checks
    the link with B; a robot that does not answer raises at once, with a
    message naming the port and what to check.

    `clock` times every deadline and every encoder sample; pass the experiment's
    clock so that samples share its time line (and a `SimulatedClock` together
    with a `sim://` robot for runs faster than real time).

    `on_link_event(kind, detail)` is called for every fault the link recovers
    from or reports (`timeout`, `garbled`, `out_of_step`, `rejected`, `stray`,
    `resync`, `reconnect`, `reset`), so that a session can record them.

    `rtscts` turns on hardware flow control, which the K-Team radio base needs (at 9600 baud);
    the cable to the robot's own connector has no RTS/CTS lines and wants it off. `wire_log`
    is given every byte written (`>`) and read (`<`) and the port's openings and losses, for a
    transcript the tests can replay (`drivers.wire_log`).
    """

    max_speed: int = MAX_SPEED_UNITS

    def __init__(
        self,
        url: str,
        *,
        baud: int = DEFAULT_BAUD,
        reply_timeout: float = 0.2,
        retries: int = 3,
        clock: Clock | None = None,
        ticks_per_rev: float = DEFAULT_TICKS_PER_REV,
        quiet: float = 0.02,
        max_drain: float = 1.0,
        reconnect_timeout: float = 2.0,
        on_link_event: LinkEventHandler | None = None,
        rtscts: bool = False,
        wire_log: WireLog | None = None,
    ) -> None:
        if baud not in BAUD_RATES:
            raise ValueError(
                f"baud rate {baud} is not one the Khepera II offers: choose one of "
                + ", ".join(str(b) for b in BAUD_RATES)
            )
        if reply_timeout <= 0 or quiet <= 0 or retries < 0 or max_drain < quiet:
            raise ValueError("reply_timeout and quiet must be positive, retries >= 0, max_drain >= quiet")
        self.url = url
        self.baud = baud
        self.rtscts = bool(rtscts)
        self._wire = wire_log
        # Any positive number: a gearbox makes it 2796.8 as readily as 600.
        ticks = float(ticks_per_rev)
        self.ticks_per_rev: float = int(ticks) if ticks.is_integer() else ticks
        self.speed_unit = PULSES_PER_S_PER_UNIT * 2.0 * math.pi / self.ticks_per_rev
        self.stats = LinkStats()
        self.firmware: Version | None = None
        self._reply_timeout = float(reply_timeout)
        self._retries = int(retries)
        self._clock: Clock = clock or MonotonicClock()
        self._quiet = float(quiet)
        self._max_drain = float(max_drain)
        self._reconnect_timeout = float(reconnect_timeout)
        self._on_event = on_link_event
        # Granularity of deadline checks: a read returns as soon as a byte arrives,
        # so this only bounds how late a timeout is noticed.
        self._poll = min(0.01, self._quiet / 2.0)
        self._lock = threading.RLock()
        self._link = KheperaLink(self._retries)
        self._unwrap = (Int32Unwrapper(), Int32Unwrapper())
        # The wait the link armed: until `_deadline`; a drain (`_draining`) moves it on with every
        # byte, up to `_drain_limit`.
        self._deadline = 0.0
        self._draining = False
        self._drain_limit = 0.0
        self._t_sent = 0.0  # when the command (not a barrier) was last written
        self._closed = False
        self._port: serial.SerialBase | None = self._open_port()
        try:
            # A new link drains first (the banner of a robot just switched on), and a banner
            # during this first B costs a try instead of failing it.
            reply = self._exchange(ReadVersion(), opening=True)
        except RobotLinkError:
            self._close_port()
            self._closed = True
            raise
        assert isinstance(reply[0], Version)
        self.firmware = reply[0]

    # ------------------------------------------------------------------ public API

    def version(self) -> str:
        reply = self._query(ReadVersion(), Version)
        self.firmware = reply
        return f"K-Team Khepera II, BIOS {reply.bios}, protocol {reply.protocol}"

    def set_speed(self, left: float, right: float) -> tuple[int, int]:
        """Wheel speeds in units of 1 pulse / 10 ms, rounded to the nearest integer here.

        Rounding happens after the caller scaled to robot units, so a slow speed
        is never truncated to zero. Returns the integers sent.
        """
        units = (_to_units(left, "left"), _to_units(right, "right"))
        self._exchange(SetSpeed(*units))
        return units

    def stop(self) -> None:
        self._exchange(SetSpeed(0, 0))

    def read_encoders(self) -> EncoderReading:
        # Under the (re-entrant) lock, so that no G from another thread lands between the
        # reply and the unwrapping of it.
        with self._lock:
            reply, t0, t1 = self._exchange(ReadCounters())
            assert isinstance(reply, Counters)
            left = self._unwrap[0].update(reply.left)
            right = self._unwrap[1].update(reply.right)
        return EncoderReading(0.5 * (t0 + t1), left, right, t1 - t0)

    def reset_counters(self) -> None:
        self.set_counters(0, 0)

    def set_counters(self, left: int, right: int) -> None:
        """Overwrite the robot's counters (G); readings continue from these values."""
        with self._lock:
            self._exchange(SetCounters(left, right))
            self._unwrap[0].rebase(left)
            self._unwrap[1].rebase(right)

    def read_speed(self) -> tuple[int, int]:
        """Measured wheel speeds (E), in units of 1 pulse / 10 ms."""
        reply = self._query(ReadSpeed(), WheelSpeeds)
        return reply.left, reply.right

    def set_position_targets(self, left: int, right: int) -> None:
        """Move each wheel to an absolute count (C), in the unwrapped frame of `read_encoders`.

        The robot follows the J profile (`set_profile`). Targets must fall
        inside the robot's 32-bit counter range: reset the counters first if a
        long run has carried them near the roll-over.
        """
        with self._lock:
            raw = (self._unwrap[0].to_raw(left), self._unwrap[1].to_raw(right))
            self._exchange(SetPositionTargets(*raw))

    def set_profile(
        self,
        max_speed: int,
        acceleration: int,
        max_speed_right: int | None = None,
        acceleration_right: int | None = None,
    ) -> None:
        """Profile for C (J): max speed in pulses / 10 ms, acceleration in (pulse/256) / (10 ms)^2."""
        self._exchange(
            SetProfile(
                max_speed,
                acceleration,
                max_speed if max_speed_right is None else max_speed_right,
                acceleration if acceleration_right is None else acceleration_right,
            )
        )

    def motion_status(self) -> MotionStatus:
        """Per wheel: target reached, controller mode (as sent: its meaning is disputed), error."""
        return self._query(ReadMotionStatus(), MotionStatus)

    def set_leds(self, led0: bool | None = None, led1: bool | None = None) -> None:
        """Switch the two user LEDs; None leaves one as it is."""
        for led, state in ((0, led0), (1, led1)):
            if state is not None:
                self._exchange(SetLed(led, LedAction.ON if state else LedAction.OFF))

    def proximity(self) -> tuple[int, ...]:
        """The 8 infrared proximity readings, 0-1023, larger is closer."""
        return self._query(ReadProximity(), Proximity).readings

    def ambient_light(self) -> tuple[int, ...]:
        """The 8 ambient-light readings, 0-1023 (about 500 in the dark, lower with light)."""
        return self._query(ReadAmbient(), Ambient).readings

    def set_speed_pid(self, kp: int, ki: int, kd: int) -> None:
        self._exchange(SetSpeedPid(kp, ki, kd))

    def set_position_pid(self, kp: int, ki: int, kd: int) -> None:
        self._exchange(SetPositionPid(kp, ki, kd))

    @property
    def is_open(self) -> bool:
        return self._port is not None and not self._closed

    def close(self) -> None:
        """Stop the robot (with retries), then release the port. Safe to call twice.

        If the stop fails the port is still closed and the error is raised, since
        the robot may still be moving and the operator must know.
        """
        with self._lock:
            if self._closed:
                return
            try:
                if self._port is not None:
                    self._stop_for_close()
            finally:
                self._closed = True
                self._close_port()

    def __enter__(self) -> KheperaII:
        return self

    def __exit__(self, exc_type: object, exc: BaseException | None, tb: object) -> None:
        try:
            self.close()
        except RobotLinkError as stop_error:
            if exc is None:
                raise
            # Do not hide the error that left the block; attach the stop failure to it.
            exc.add_note(f"and then: {stop_error}")

    def __repr__(self) -> str:
        return f"KheperaII({self.url!r}, baud={self.baud}" + (", rtscts=True)" if self.rtscts else ")")

    # ------------------------------------------------------------------ exchange

    def _query(self, command: Command, reply_type: type[R]) -> R:
        reply = self._exchange(command)[0]
        assert isinstance(reply, reply_type)
        return reply

    def _exchange(self, command: Command, *, opening: bool = False) -> tuple[Reply, float, float]:
        """Send `command` and return (reply, send time, reply time), as `KheperaLink` decides."""
        with self._lock:
            if self._closed and not opening:
                raise RobotDisconnected(f"the connection to the Khepera II on {self.url} is closed")
            if self._port is None:
                raise RobotDisconnected(
                    f"the serial port {self.url} was lost earlier in this run: check the cable "
                    "and the robot's power, then start again"
                )
            try:
                self._take_waiting()  # lines that came unasked since the last exchange are stray
                self._transmit(self._link.send(command, banner_expected=opening), barrier=False)
                while True:
                    event = self._link.next_event()
                    if event is NEED_DATA:
                        self._wait()
                        continue
                    done = self._carry_out(event)
                    if done is not None:
                        return done
            except BaseException:
                # An interrupt or a raising event handler: the exchange is over; its write stays
                # outstanding in the link, so a late reply to it is never taken for another's.
                self._link.abandon()
                raise

    def _carry_out(self, event: object) -> tuple[Reply, float, float] | None:
        """Carry out one event of the link; the exchange's result when it ends."""
        if isinstance(event, ReplyReceived):
            self.stats.exchanges += 1
            return event.reply, self._t_sent, self._clock.now()
        if isinstance(event, Transmit):
            if event.barrier:
                self.stats.resyncs += 1
                command = self._link.command
                assert command is not None
                self._note("resync", f"barrier {event.command.text()!r} before {command.text()!r}")
            self._transmit(event.data, barrier=event.barrier)
        elif isinstance(event, AwaitQuiet):
            now = self._clock.now()
            self._draining = True
            self._drain_limit = now + self._max_drain
            self._deadline = now + self._quiet
        elif isinstance(event, LinkFault):
            counter = _FAULT_COUNTERS.get(event.kind)
            if counter is not None:
                setattr(self.stats, counter, getattr(self.stats, counter) + 1)
            self._note(event.kind.value, event.detail)
        elif isinstance(event, Retry):
            self.stats.retries += 1
        elif isinstance(event, ResetSeen):
            self._after_reset()
        elif isinstance(event, ExchangeFailed):
            self.stats.failures += 1
            raise self._give_up(event)
        return None

    def _deadline_span(self, request_bytes: int) -> float:
        return self._reply_timeout + wire_time(request_bytes + _LONGEST_REPLY, self.baud)

    # ------------------------------------------------------------------ port I/O

    def _transmit(self, data: bytes, *, barrier: bool) -> None:
        """Write what the link asks for and arm its reply deadline; tell the link if the port failed."""
        if not data:
            return  # the link drains or sends a barrier first; the command comes as a Transmit event
        now = self._clock.now()
        if not barrier:
            self._t_sent = now
        self._draining = False
        self._deadline = now + self._deadline_span(len(data))
        try:
            self._write(data)
        except _WriteBlocked:
            self._link.timeout()
        except _PortLost as exc:
            self._reconnect(exc)

    def _wait(self) -> None:
        """One step of the armed wait: report it over to the link, or feed it what arrived."""
        if self._clock.now() >= self._deadline:
            self._link.timeout()
            return
        try:
            data = self._read_some()
        except _PortLost as exc:
            self._reconnect(exc)
            return
        if data:
            self._link.receive_data(data)
            if self._draining:
                self._deadline = min(self._clock.now() + self._quiet, self._drain_limit)

    def _take_waiting(self) -> None:
        assert self._port is not None
        try:
            waiting = self._port.in_waiting
            if waiting:
                data = self._port.read(waiting)
                self._logged("<", data)
                self._link.receive_data(data)
        except (serial.SerialException, OSError) as exc:
            self._reconnect(_PortLost(exc))

    def _write(self, data: bytes) -> None:
        assert self._port is not None
        try:
            self._port.write(data)
        except serial.SerialTimeoutException:
            self._port_event("write blocked")
            raise _WriteBlocked() from None
        except (serial.SerialException, OSError) as exc:
            raise _PortLost(exc) from None
        self._logged(">", data)

    def _read_some(self) -> bytes:
        assert self._port is not None
        try:
            waiting = self._port.in_waiting
            data = self._port.read(waiting if waiting > 0 else 1)
        except (serial.SerialException, OSError) as exc:
            raise _PortLost(exc) from None
        self._logged("<", data)
        return data

    def _logged(self, direction: str, data: bytes) -> None:
        if self._wire is not None and data:
            self._wire(direction, bytes(data))

    def _port_event(self, event: str) -> None:
        if self._wire is not None:
            self._wire.port(event)

    # ------------------------------------------------------------------ port

    def _open_port(self) -> serial.SerialBase:
        kwargs: dict[str, object] = {
            "baudrate": self.baud,
            "bytesize": serial.EIGHTBITS,
            "parity": serial.PARITY_NONE,
            "stopbits": serial.STOPBITS_TWO,
            "xonxoff": False,
            "rtscts": self.rtscts,
            "dsrdtr": False,
            "timeout": self._poll,
            "write_timeout": 1.0,
        }
        if "://" not in self.url:
            kwargs["exclusive"] = True  # a real port: no second program may talk to the robot
        try:
            port = serial.serial_for_url(self.url, **kwargs)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise self._port_error(exc) from None
        self._port_event(f"open {self.url} {self.baud} 8N2" + (" rtscts" if self.rtscts else ""))
        return port

    def _port_error(self, exc: BaseException) -> RobotPortError:
        code = getattr(exc, "errno", None)
        if code is None and isinstance(exc.args[0] if exc.args else None, int):
            code = exc.args[0]
        if code in (errno.ENOENT, errno.ENODEV, errno.ENXIO):
            hint = "check that the cable or USB adapter is plugged in, and run 'labtool ports' to list ports"
        elif code in (errno.EACCES, errno.EPERM):
            hint = "add your user to the 'dialout' group (then log in again), or ask for access to the port"
        elif code in (errno.EAGAIN, errno.EBUSY, errno.EWOULDBLOCK):
            hint = "another program is using the port: close it (a terminal program, another labtool)"
        elif isinstance(exc, ValueError):
            hint = "give a device path such as /dev/ttyUSB0, or socket://HOST:PORT"
        else:
            hint = "check the port name, the cable, and run 'labtool ports' to list ports"
        return RobotPortError(f"cannot open the robot's port {self.url} ({exc}): {hint}")

    def _close_port(self) -> None:
        port, self._port = self._port, None
        if port is not None:
            with contextlib.suppress(serial.SerialException, OSError):
                port.close()
            self._port_event("close")

    def _reconnect(self, lost: _PortLost) -> None:
        """The port failed: reopen it (a USB adapter re-enumerating, a socket reconnecting) or give up."""
        self._port_event(f"lost {lost.cause}")
        self._close_port()
        deadline = self._clock.now() + self._reconnect_timeout
        while True:
            try:
                self._port = self._open_port()
                break
            except RobotPortError:
                if self._clock.now() >= deadline:
                    self.stats.failures += 1
                    raise RobotDisconnected(
                        f"the serial port {self.url} failed ({lost.cause}) and did not come back "
                        f"within {self._reconnect_timeout:g} s: check the USB cable or adapter and "
                        "the robot's power, then start the run again"
                    ) from None
                self._clock.sleep(0.1)
        self.stats.reconnects += 1
        self._note("reconnect", str(lost.cause))
        self._link.reconnected()

    def _after_reset(self) -> None:
        """The robot restarted: its counters begin again from zero, so unwrapping starts afresh."""
        self.stats.resets += 1
        self._note("reset", "start-up banner received")
        for unwrap in self._unwrap:
            unwrap.forget()

    def _stop_for_close(self) -> None:
        try:
            self.stop()
        except RobotReset:
            self.stop()  # a reset stops the motors anyway; confirm and move on
        except RobotLinkError as exc:
            raise type(exc)(
                f"could not stop the robot before closing: {exc}. It may still be moving: "
                "lift it or switch it off"
            ) from None

    def _note(self, kind: str, detail: str) -> None:
        if self._on_event is not None:
            self._on_event(kind, detail)

    def _give_up(self, failed: ExchangeFailed) -> RobotLinkError:
        """The operator's sentence for an exchange the link gave up on: what happened and what to check."""
        command, tries = failed.command, failed.tries
        where = f"the Khepera II on {self.url} at {self.baud} baud"
        if failed.reason is FaultKind.RESET:
            return RobotReset(
                f"the Khepera II on {self.url} restarted during the run (its start-up banner arrived): "
                "its counters were zeroed and it stopped; check the battery charge and the power "
                "connector, then start the run again"
            )
        if failed.reason is FaultKind.REJECTED:
            return RobotRejected(
                f"{where} refused {command.text()!r} ({failed.last_line!r}, {tries} tries): check that "
                "the mode switch selects the serial-protocol mode and that the firmware supports it"
            )
        if failed.reason is FaultKind.TIMEOUT:
            heard = "" if failed.heard is None else f"; the last line received was {failed.heard!r}"
            return RobotTimeout(
                f"{where} did not answer {command.text()!r} ({tries} tries, {self._reply_timeout:g} s "
                f"each{heard}): check that the robot is switched on and charged, that the cable is "
                f"plugged in, and that the mode switch selects the serial protocol at {self.baud} baud"
                + ("" if self.rtscts else " (through the K-Team radio base: 9600 baud with --rtscts)")
            )
        return RobotGarbled(
            f"{where} sent unreadable or out-of-step replies to {command.text()!r} ({tries} tries, "
            f"last {failed.last_line!r}): check that the baud rate {self.baud} matches the robot's "
            "mode switch, and check the cable"
        )


def _to_units(value: float, name: str) -> int:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} speed must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{name} speed must be finite, got {value!r}")
    units = round(v)
    if abs(units) > MAX_SPEED_UNITS:
        raise ValueError(f"{name} speed {v:g} is outside +-{MAX_SPEED_UNITS} units")
    return units

