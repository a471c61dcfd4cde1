"""The Khepera II serial protocol, sans-I/O: commands to bytes, bytes to lines, lines to replies.

Nothing here touches a port, a clock or a thread (the h11 model): the driver on
the host and the simulated robot both build on these functions, so the two ends
of every test speak through the same definitions and a fix lands on both sides.

The facts (line format, reply letters, argument ranges) are collected in
docs/background/khepera-protocol.md. In short: a command is an upper-case letter,
then `,`-separated signed decimal integers, ended by LF (CR is accepted); a
reply is the same letter in lower case with its values, ended by CRLF; a setter
answers with the bare letter. `Command not found` and `z,...` are the robot's
own error lines. There is no checksum, so a noise burst that turns one digit
into another cannot be detected by any driver of this protocol; noise that sets
the high bit or breaks the framing can, and this module reports it as a typed
error rather than a value.

Host side: build a command (`SetSpeed(10, -10)`), send `encode_command(cmd)`,
feed received bytes to a `LineFramer`, give each line to `parse_reply(line, cmd)`.
Robot side: `parse_command(line)`, then `encode_reply(reply)` or one of the
error lines.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, fields
from typing import ClassVar

INT32_MIN = -(2**31)
INT32_MAX = 2**31 - 1
# |D| <= 127 pulses / 10 ms is the range the firmware accepts (about 1 m/s).
MAX_SPEED_UNITS = 127
# Proximity and ambient sensors are 10-bit ADC readings.
SENSOR_MAX = 1023
SENSOR_COUNT = 8
LED_COUNT = 2
# The longest real reply (`k,...` or `n,...`) is under 60 characters; the
# reset banner is under 80. Anything much longer is noise without a line end.
MAX_LINE = 256

COMMAND_NOT_FOUND = "Command not found"
PROTOCOL_ERROR = "z,Protocol error"
# The first line the ROM prints after a reset. The note records it as
# `ROM of minirobot KHEPERA ...`; the full wording differs between ROM versions,
# so a reset is recognised by this prefix or by the word KHEPERA.
BANNER_PREFIX = "ROM of minirobot"
REPLY_END = b"\r\n"
COMMAND_END = b"\n"

_INT = re.compile(r"-?[0-9]{1,11}")
# What the firmware's printf("%d") writes: no leading zero, no "-0". A reply spelt otherwise was
# garbled on the way (a digit lost or changed), so it is refused and the request is retried --
# unless the whole reply reads as one other printf conversion (`printf_values`).
_CANONICAL_INT = re.compile(r"0|-?[1-9][0-9]{0,10}")
# A number as some printf conversion may write it: padded with spaces or zeros, signed with '+'.
_PADDED_INT = re.compile(r" *[+-]?[0-9]{1,11} *")
# The conversions a firmware may use for every number of a reply: "%+d", "% d", "%5d", "%-5d",
# "%05d", "%+05d", ... (the width is found from the reply). One conversion for all the numbers of
# a line: "h,+1,2" or "h,00,0" is no printf's output, so it is still refused as garbled.
_PRINTF_FLAGS = ("", "+", " ", "0", "+0", " 0", "-", "-+", "- ")
_VERSION_FIELD = re.compile(r"[0-9A-Za-z.]{1,16}")


# --------------------------------------------------------------------------- errors


class ProtocolError(Exception):
    """Base of everything this module raises or reports for bytes it cannot accept."""


class InvalidArgument(ProtocolError, ValueError):
    """A command argument outside what the robot accepts (caught before it reaches the wire)."""


class FramingError(ProtocolError):
    """Bytes that do not form a usable line (reported by `LineFramer.feed`, not raised)."""


class LineTooLong(FramingError):
    """More than `max_line` bytes without a line end: the line was discarded, not buffered."""

    def __init__(self, discarded: int, max_line: int) -> None:
        super().__init__(f"line longer than {max_line} bytes discarded ({discarded} bytes)")
        self.discarded = discarded
        self.max_line = max_line


class GarbledLine(FramingError):
    """A line with bytes outside printable ASCII: noise, or a baud-rate mismatch."""

    def __init__(self, raw: bytes) -> None:
        super().__init__(f"line with non-ASCII or control bytes: {raw[:40]!r}")
        self.raw = raw


class ReplyError(ProtocolError):
    """A line that is not the reply the host expected; `line` is what arrived."""

    def __init__(self, message: str, line: str) -> None:
        super().__init__(message)
        self.line = line


class CommandNotFound(ReplyError):
    """The robot did not recognise the command (`Command not found`)."""


class RobotError(ReplyError):
    """The robot refused the command with a `z,...` line (bad arguments)."""


class UnexpectedReply(ReplyError):
    """A well-formed reply to a different command: the link is out of step."""

    def __init__(self, line: str, expected: str) -> None:
        super().__init__(f"expected a '{expected}' reply, got {line!r}", line)
        self.expected = expected


class MalformedReply(ReplyError):
    """A line with the right letter but the wrong values, or no reply shape at all."""


class BannerSeen(ReplyError):
    """The ROM's start-up banner: the robot has been reset (counters zeroed, motors stopped)."""


class UnknownCommand(ProtocolError):
    """Robot side: a line that names no command (the robot answers `Command not found`)."""


# --------------------------------------------------------------------------- validation


def _check_int(name: str, value: object, lo: int, hi: int) -> int:
    # bool is an int in Python; a True speed is a bug, not 1.
    if isinstance(value, bool) or not isinstance(value, int):
        raise InvalidArgument(f"{name} must be an integer, got {value!r}")
    if not lo <= value <= hi:
        raise InvalidArgument(f"{name} must be in [{lo}, {hi}], got {value}")
    return value


def _parse_int(text: str, pattern: re.Pattern[str] = _INT) -> int:
    """Strict signed decimal: Python's int() also takes ' 1', '+1' and '1_0', the robot never sends them."""
    if not pattern.fullmatch(text):
        raise ValueError(text)
    return int(text)


# --------------------------------------------------------------------------- commands


@dataclass(frozen=True)
class Command:
    """A command the host sends; subclasses fix the letter and validate their fields."""

    letter: ClassVar[str]
    # The reply's letter is the command's in lower case; setters answer with it bare.
    setter: ClassVar[bool] = False

    @property
    def reply_letter(self) -> str:
        return self.letter.lower()

    def args(self) -> tuple[int, ...]:
        return tuple(getattr(self, f.name) for f in fields(self))

    def text(self) -> str:
        return ",".join([self.letter, *(str(a) for a in self.args())])


@dataclass(frozen=True)
class ReadVersion(Command):
    """B: BIOS and protocol versions; the cheapest harmless query, used as the link check."""

    letter: ClassVar[str] = "B"


@dataclass(frozen=True)
class SetSpeed(Command):
    """D: wheel speeds in pulses per 10 ms, for the speed PID."""

    letter: ClassVar[str] = "D"
    setter: ClassVar[bool] = True
    left: int
    right: int

    def __post_init__(self) -> None:
        _check_int("left speed", self.left, -MAX_SPEED_UNITS, MAX_SPEED_UNITS)
        _check_int("right speed", self.right, -MAX_SPEED_UNITS, MAX_SPEED_UNITS)


@dataclass(frozen=True)
class ReadSpeed(Command):
    """E: measured wheel speeds, pulses per 10 ms (noisy)."""

    letter: ClassVar[str] = "E"


@dataclass(frozen=True)
class SetCounters(Command):
    """G: overwrite the two position counters."""

    letter: ClassVar[str] = "G"
    setter: ClassVar[bool] = True
    left: int
    right: int

    def __post_init__(self) -> None:
        _check_int("left counter", self.left, INT32_MIN, INT32_MAX)
        _check_int("right counter", self.right, INT32_MIN, INT32_MAX)


@dataclass(frozen=True)
class ReadCounters(Command):
    """H: the position counters (signed 32-bit, they roll over)."""

    letter: ClassVar[str] = "H"


@dataclass(frozen=True)
class SetPositionTargets(Command):
    """C: move each wheel to an absolute counter value along the J profile."""

    letter: ClassVar[str] = "C"
    setter: ClassVar[bool] = True
    left: int
    right: int

    def __post_init__(self) -> None:
        _check_int("left target", self.left, INT32_MIN, INT32_MAX)
        _check_int("right target", self.right, INT32_MIN, INT32_MAX)


@dataclass(frozen=True)
class SetProfile(Command):
    """J: speed profile for C. Max speed in pulses / 10 ms; acceleration in (pulse/256) / (10 ms)^2.

    K-Team's defaults are 20 and 64. KiKS accepts a two-argument form (one
    profile for both wheels); the robot side here accepts both forms, the host
    always sends four.
    """

    letter: ClassVar[str] = "J"
    setter: ClassVar[bool] = True
    max_left: int
    acc_left: int
    max_right: int
    acc_right: int

    def __post_init__(self) -> None:
        _check_int("left max speed", self.max_left, 1, MAX_SPEED_UNITS)
        _check_int("left acceleration", self.acc_left, 1, 255)
        _check_int("right max speed", self.max_right, 1, MAX_SPEED_UNITS)
        _check_int("right acceleration", self.acc_right, 1, 255)


@dataclass(frozen=True)
class ReadMotionStatus(Command):
    """K: per wheel, target reached, controller mode, and error."""

    letter: ClassVar[str] = "K"


class LedAction:
    OFF = 0
    ON = 1
    TOGGLE = 2


@dataclass(frozen=True)
class SetLed(Command):
    """L: LED 0 or 1; action 0 off, 1 on, 2 toggle."""

    letter: ClassVar[str] = "L"
    setter: ClassVar[bool] = True
    led: int
    action: int

    def __post_init__(self) -> None:
        _check_int("LED number", self.led, 0, LED_COUNT - 1)
        _check_int("LED action", self.action, 0, 2)


@dataclass(frozen=True)
class ReadProximity(Command):
    """N: the 8 infrared proximity readings, 0-1023, larger is closer."""

    letter: ClassVar[str] = "N"


@dataclass(frozen=True)
class ReadAmbient(Command):
    """O: the 8 ambient-light readings, 0-1023, about 500 in the dark."""

    letter: ClassVar[str] = "O"


# PID gains are positive integers; the manual's defaults are in the thousands.
_PID_MAX = 65535


@dataclass(frozen=True)
class SetSpeedPid(Command):
    """A: speed PID gains (K-Team defaults 3800, 800, 100)."""

    letter: ClassVar[str] = "A"
    setter: ClassVar[bool] = True
    kp: int
    ki: int
    kd: int

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kd"):
            _check_int(f"speed PID {name}", getattr(self, name), 0, _PID_MAX)


@dataclass(frozen=True)
class SetPositionPid(Command):
    """F: position PID gains (K-Team defaults 3000, 20, 4000)."""

    letter: ClassVar[str] = "F"
    setter: ClassVar[bool] = True
    kp: int
    ki: int
    kd: int

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kd"):
            _check_int(f"position PID {name}", getattr(self, name), 0, _PID_MAX)


COMMANDS: dict[str, type[Command]] = {
    cls.letter: cls
    for cls in (
        ReadVersion,
        SetSpeed,
        ReadSpeed,
        SetCounters,
        ReadCounters,
        SetPositionTargets,
        SetProfile,
        ReadMotionStatus,
        SetLed,
        ReadProximity,
        ReadAmbient,
        SetSpeedPid,
        SetPositionPid,
    )
}


def encode_command(command: Command) -> bytes:
    """The exact bytes to write, e.g. b'D,10,-10\\n'."""
    return command.text().encode("ascii") + COMMAND_END


def parse_command(line: str) -> Command:
    """Robot side: a line as received (no terminator) to a command.

    Raises `UnknownCommand` when the letter names no command and
    `InvalidArgument` when it does but the arguments are wrong, the two cases
    the robot answers with `Command not found` and `z,Protocol error`.
    """
    parts = line.split(",")
    cls = COMMANDS.get(parts[0])
    if cls is None:
        raise UnknownCommand(f"no command {parts[0][:20]!r}")
    try:
        values = [_parse_int(p) for p in parts[1:]]
    except ValueError:
        raise InvalidArgument(f"{cls.letter}: arguments must be signed integers") from None
    expected = len(fields(cls))
    if cls is SetProfile and len(values) == 2:
        values = values * 2  # KiKS's short form: one profile for both wheels
    if len(values) != expected:
        raise InvalidArgument(f"{cls.letter} takes {expected} arguments, got {len(values)}")
    return cls(*values)


# --------------------------------------------------------------------------- replies


@dataclass(frozen=True)
class Reply:
    """A reply from the robot; `letter` is the lower-case echo of the command."""

    letter: ClassVar[str]

    def values(self) -> tuple[object, ...]:
        return tuple(getattr(self, f.name) for f in fields(self))


@dataclass(frozen=True)
class Ack(Reply):
    """A setter's bare-letter reply; `command` is the upper-case letter it acknowledges."""

    letter: ClassVar[str] = ""
    command: str

    def __post_init__(self) -> None:
        if self.command not in COMMANDS or not COMMANDS[self.command].setter:
            raise InvalidArgument(f"{self.command!r} is not a setter command")

    def text(self) -> str:
        return self.command.lower()


@dataclass(frozen=True)
class Version(Reply):
    """b,<bios>,<protocol>, e.g. b,5.01,5.00."""

    letter: ClassVar[str] = "b"
    bios: str
    protocol: str

    def __post_init__(self) -> None:
        for name in ("bios", "protocol"):
            if not _VERSION_FIELD.fullmatch(getattr(self, name)):
                raise InvalidArgument(f"version {name} must be a short dotted number")


@dataclass(frozen=True)
class WheelSpeeds(Reply):
    """e,l,r: measured speeds, pulses per 10 ms."""

    letter: ClassVar[str] = "e"
    left: int
    right: int

    def __post_init__(self) -> None:
        _check_int("left speed", self.left, INT32_MIN, INT32_MAX)
        _check_int("right speed", self.right, INT32_MIN, INT32_MAX)


@dataclass(frozen=True)
class Counters(Reply):
    """h,l,r: the raw signed 32-bit position counters."""

    letter: ClassVar[str] = "h"
    left: int
    right: int

    def __post_init__(self) -> None:
        _check_int("left counter", self.left, INT32_MIN, INT32_MAX)
        _check_int("right counter", self.right, INT32_MIN, INT32_MAX)


@dataclass(frozen=True)
class WheelMotion:
    """One wheel's part of a K reply.

    `mode` is passed through as sent: sources disagree on whether 0 means
    position or speed control (docs/background/khepera-protocol.md).
    """

    target_reached: bool
    mode: int
    error: int


@dataclass(frozen=True)
class MotionStatus(Reply):
    """k,t1,m1,e1,t2,m2,e2: left wheel first, as in every other two-wheel command."""

    letter: ClassVar[str] = "k"
    left: WheelMotion
    right: WheelMotion

    def text(self) -> str:
        parts = []
        for w in (self.left, self.right):
            parts += [str(int(w.target_reached)), str(w.mode), str(w.error)]
        return ",".join(["k", *parts])


@dataclass(frozen=True)
class _SensorReply(Reply):
    readings: tuple[int, ...]

    def __post_init__(self) -> None:
        if not isinstance(self.readings, tuple) or len(self.readings) != SENSOR_COUNT:
            raise InvalidArgument(f"{SENSOR_COUNT} sensor readings expected")
        for v in self.readings:
            _check_int("sensor reading", v, 0, SENSOR_MAX)


@dataclass(frozen=True)
class Proximity(_SensorReply):
    """n,v0..v7."""

    letter: ClassVar[str] = "n"


@dataclass(frozen=True)
class Ambient(_SensorReply):
    """o,v0..v7."""

    letter: ClassVar[str] = "o"


def _reply_text(reply: Reply, number_format: str = "%d") -> str:
    if isinstance(reply, Ack):
        return reply.text()
    if isinstance(reply, Version):
        return ",".join([reply.letter, reply.bios, reply.protocol])
    if isinstance(reply, MotionStatus):
        numbers: list[int] = []
        for w in (reply.left, reply.right):
            numbers += [int(w.target_reached), w.mode, w.error]
    elif isinstance(reply, _SensorReply):
        numbers = list(reply.readings)
    else:
        numbers = [int(v) for v in reply.values()]
    return ",".join([reply.letter, *(number_format % v for v in numbers)])


def encode_reply(reply: Reply, number_format: str = "%d") -> bytes:
    """Robot side: the exact bytes of a reply, e.g. b'h,120,-4\\r\\n'; `number_format` is the
    firmware's printf conversion for its numbers (K-Team's "%d"; another firmware's "%+5d")."""
    return _reply_text(reply, number_format).encode("ascii") + REPLY_END


def encode_line(text: str) -> bytes:
    """Robot side: any other line the robot prints (errors, banner), with its CRLF."""
    return text.encode("ascii") + REPLY_END


def is_banner(line: str) -> bool:
    return line.startswith(BANNER_PREFIX) or "KHEPERA" in line.upper()


def _values(line: str, letter: str, count: int) -> list[int]:
    parts = line.split(",")
    if len(parts) != count + 1:
        raise MalformedReply(
            f"'{letter}' reply should carry {count} values, got {len(parts) - 1}: {line!r}", line
        )
    try:
        return [_parse_int(p, _CANONICAL_INT) for p in parts[1:]]
    except ValueError:
        pass
    values = printf_values(parts[1:])
    if values is None:
        raise MalformedReply(f"'{letter}' reply with a value that is not an integer: {line!r}", line)
    return values


def printf_values(fields: list[str]) -> list[int] | None:
    """The integers of a reply whose numbers one printf conversion wrote, padded or signed (a
    firmware may print "%+5d" where K-Team's prints "%d"); None when no single conversion writes
    every field exactly so -- a field garbled on the way, a lost digit beside a padded one.

    The reply is reproduced, not merely parsed: Python's `%` formatting follows C's printf for
    `d` conversions, so "h,  +12,   -4" is accepted as "%+5d" and "h,1, 2" is not.
    """
    if not fields or not all(_PADDED_INT.fullmatch(f) for f in fields):
        return None
    values = [int(f) for f in fields]
    widest = max(len(f) for f in fields)
    for flags in _PRINTF_FLAGS:
        for width in range(widest + 1):
            spec = f"%{flags}{width or ''}d"
            if all(spec % v == f for v, f in zip(values, fields, strict=True)):
                return values
    return None


def parse_reply(line: str, command: Command) -> Reply:
    """Host side: the reply `line` (terminator stripped) to `command`, as a typed reply.

    Raises `CommandNotFound`, `RobotError` (a `z,` line), `BannerSeen` (the robot
    was reset), `UnexpectedReply` (a reply for another command: out of step) or
    `MalformedReply`; never anything else, whatever the line holds.
    """
    if line == COMMAND_NOT_FOUND:
        raise CommandNotFound(f"the robot does not know command {command.letter}", line)
    if line.startswith("z,") or line == "z":
        raise RobotError(f"the robot refused {command.text()!r}: {line[2:]!r}", line)
    if is_banner(line):
        raise BannerSeen("the robot printed its start-up banner: it was reset", line)
    head = line.split(",", 1)[0]
    if len(head) != 1 or not ("a" <= head <= "z"):
        raise MalformedReply(f"not a reply: {line!r}", line)
    letter = command.reply_letter
    if head != letter:
        raise UnexpectedReply(line, letter)
    try:
        return _parse_values(line, command)
    except InvalidArgument as exc:
        raise MalformedReply(f"'{letter}' reply out of range ({exc}): {line!r}", line) from None


def _parse_values(line: str, command: Command) -> Reply:
    letter = command.reply_letter
    if command.setter:
        if line != letter:
            raise MalformedReply(f"'{letter}' acknowledgement with values: {line!r}", line)
        return Ack(command.letter)
    if isinstance(command, ReadVersion):
        parts = line.split(",")
        if len(parts) != 3:
            raise MalformedReply(f"'b' reply should carry 2 versions: {line!r}", line)
        return Version(parts[1], parts[2])
    if isinstance(command, ReadSpeed):
        return WheelSpeeds(*_values(line, letter, 2))
    if isinstance(command, ReadCounters):
        return Counters(*_values(line, letter, 2))
    if isinstance(command, ReadMotionStatus):
        v = _values(line, letter, 6)
        if any(flag not in (0, 1) for flag in (v[0], v[3])):
            raise MalformedReply(f"'k' reply with a target flag other than 0/1: {line!r}", line)
        return MotionStatus(
            WheelMotion(bool(v[0]), v[1], v[2]), WheelMotion(bool(v[3]), v[4], v[5])
        )
    if isinstance(command, ReadProximity):
        return Proximity(tuple(_values(line, letter, SENSOR_COUNT)))
    if isinstance(command, ReadAmbient):
        return Ambient(tuple(_values(line, letter, SENSOR_COUNT)))
    raise MalformedReply(f"no parser for {command.letter} replies", line)  # pragma: no cover


# --------------------------------------------------------------------------- framing

_LINE_END = re.compile(rb"[\r\n]")


class LineFramer:
    """Bytes in, complete lines out, with a bounded buffer.

    CR, LF and CRLF all end a line (the robot sends CRLF, terminals send CR or
    LF), and empty lines are dropped, so a CRLF split across two reads still
    yields one line. A line with bytes outside printable ASCII is reported as
    `GarbledLine`; one longer than `max_line` as `LineTooLong`, and its bytes
    are dropped up to the next line end instead of growing the buffer.
    """

    def __init__(self, max_line: int = MAX_LINE) -> None:
        if max_line < 1:
            raise ValueError("max_line must be positive")
        self.max_line = max_line
        self._buf = bytearray()
        self._discarding = 0  # bytes dropped so far from an over-long line; 0 = not discarding

    @property
    def pending(self) -> int:
        """Bytes held of an incomplete line."""
        return len(self._buf)

    def reset(self) -> None:
        """Forget any partial line (after draining the port)."""
        self._buf.clear()
        self._discarding = 0

    def feed(self, data: bytes) -> list[str | FramingError]:
        out: list[str | FramingError] = []
        pos, n = 0, len(data)
        while pos < n:
            m = _LINE_END.search(data, pos)
            end = m.start() if m else n
            chunk = data[pos:end]
            if self._discarding:
                self._discarding += len(chunk)
            elif len(self._buf) + len(chunk) > self.max_line:
                self._discarding = len(self._buf) + len(chunk)
                self._buf.clear()
            else:
                self._buf += chunk
            if m is None:
                break
            if self._discarding:
                out.append(LineTooLong(self._discarding, self.max_line))
                self._discarding = 0
            elif self._buf:
                out.append(_decode(bytes(self._buf)))
                self._buf.clear()
            pos = end + 1
        return out


def _decode(raw: bytes) -> str | GarbledLine:
    if all(0x20 <= b < 0x7F for b in raw):
        return raw.decode("ascii")
    return GarbledLine(raw)


# --------------------------------------------------------------------------- line timing

BAUD_RATES = (9600, 19200, 38400, 57600, 115200)
# 8 data bits, no parity, 2 stop bits, plus the start bit.
BITS_PER_CHAR = 11


def wire_time(nbytes: int, baud: int) -> float:
    """Seconds a UART at `baud` (8N2) needs to send `nbytes`."""
    return nbytes * BITS_PER_CHAR / baud
