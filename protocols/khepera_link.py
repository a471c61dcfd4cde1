"""The Khepera II link as a sans-I/O state machine: which line answers which command, and what if none does.

`KheperaLink` holds every decision the host side of the link makes and none of
its I/O (the h11 model). The caller -- drivers/khepera.py with a serial port
and a clock, or a test with plain bytes -- feeds it four inputs:

- `send(command)`: start an exchange; returns the bytes to write now (empty when
  the link must first be drained or resynchronised: the command's bytes then
  come later as a `Transmit` event);
- `receive_data(data)`: bytes read from the robot;
- `timeout()`: the wait the connection asked for is over -- after a `Transmit`,
  the reply deadline passed without the line it waits for; after an
  `AwaitQuiet`, no byte arrived for the quiet time (or the drain's own limit
  was reached);
- `reconnected()`: the transport failed and was reopened (bytes in flight are gone);
  `abandon()`: the caller stops an exchange half-way (an interrupt).

and takes events from `next_event()` until the exchange ends with
`ReplyReceived` or `ExchangeFailed`; `NEED_DATA` means "read, or call
`timeout()` when the armed wait is over". Why each rule holds:

- One command in flight, and every reply read (setters too), so a query never
  parses the previous command's answer.
- A reply is taken only when its echo letter is the command's and it parses. A
  noise line (non-ASCII, over-long, or not of the reply's shape) does not end the
  wait: the robot may still answer, so the connection keeps listening until the
  line is quiet, and a valid reply in that time is the answer (nothing else can
  be outstanding: see the next rule). Only then is the try counted as failed.
- A try that fails (no reply, noise and then silence, a reply to another
  command, `Command not found`, `z,...`) is followed by a resync: drain until
  quiet, send a *barrier* -- B, or E when the command is B, whose reply letter
  differs from the command's -- discard every line before its answer, drain
  again, resend. The robot answers in order, so once the barrier is answered no
  earlier reply can still arrive: a late reply to the failed try can never be
  taken for the answer to its resend. Every command is absolute, so a resend is
  safe. After `retries` resends the exchange gives up (`ExchangeFailed`).
- An exchange that gave up may still be answered late, so the next exchange
  starts with a resync before its command is sent.
- The ROM's banner means the robot was reset (counters zeroed, motors stopped).
  During an exchange that expects it (`banner_expected`, the first B after
  opening the port) it costs a try; otherwise it is reported (`ResetSeen`), the
  rest of the banner is drained, and the exchange fails with reason `RESET`. A
  banner between exchanges makes the next exchange fail the same way without
  sending its command: the caller must learn of the reset before it drives on.
- Lines that arrive between exchanges are stale (`STRAY` faults).

Breaking the connection's own rules (a second `send` before the first exchange
ended, a `timeout` with nothing armed) raises `LinkUsageError` at once; faults
of the far end are events, since the connection recovers from them.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from enum import Enum, StrEnum

from protocols.khepera import (
    MAX_LINE,
    Command,
    CommandNotFound,
    FramingError,
    LineFramer,
    MalformedReply,
    ProtocolError,
    ReadSpeed,
    ReadVersion,
    Reply,
    RobotError,
    UnexpectedReply,
    encode_command,
    is_banner,
    parse_reply,
)


class LinkUsageError(ProtocolError):
    """The caller broke the connection's rules (a bug in the caller, never the robot's doing)."""


class _NeedData:
    def __repr__(self) -> str:
        return "NEED_DATA"


NEED_DATA = _NeedData()
"""`next_event()` has nothing to report: read more bytes, or call `timeout()` when the armed wait is over."""


class LinkState(StrEnum):
    IDLE = "idle"  # no exchange in progress
    DRAINING = "draining"  # discarding lines until the line is quiet
    AWAITING_REPLY = "awaiting_reply"  # the command was sent
    LISTENING = "listening"  # noise instead of the reply: listening until quiet, the reply still accepted
    AWAITING_BARRIER = "awaiting_barrier"  # the barrier was sent; lines before its reply are discarded


class FaultKind(StrEnum):
    TIMEOUT = "timeout"  # no reply (or no barrier reply) before the deadline
    GARBLED = "garbled"  # a line that is not a reply: noise, wrong baud rate, over-long, malformed
    OUT_OF_STEP = "out_of_step"  # a well-formed reply to another command
    REJECTED = "rejected"  # `Command not found` or `z,...`
    STRAY = "stray"  # a line that arrived between exchanges
    LOST = "lost"  # the transport was reopened during the exchange
    RESET = "reset"  # the ROM's start-up banner


Line = str | bytes  # a line as received: text, or the raw bytes of an unreadable one


# --------------------------------------------------------------------------- events


@dataclass(frozen=True)
class ReplyReceived:
    """The exchange's answer: `reply` is the robot's reply to `command`."""

    command: Command
    reply: Reply


@dataclass(frozen=True)
class Transmit:
    """Write `data` now, then arm the reply deadline; `barrier` tells a barrier from the command itself."""

    data: bytes
    command: Command
    barrier: bool


@dataclass(frozen=True)
class AwaitQuiet:
    """Drain: keep feeding bytes, and call `timeout()` once none arrived for the quiet time."""


@dataclass(frozen=True)
class LinkFault:
    """A fault the connection saw and is handling; `line` is what arrived, if anything did."""

    kind: FaultKind
    detail: str
    line: Line | None = None


@dataclass(frozen=True)
class ResetSeen:
    """The robot printed its start-up banner: it was reset, its counters are zero and its motors stopped."""

    line: str


@dataclass(frozen=True)
class Resync:
    """A drain-and-barrier begins before `command` is sent.

    `retry`: after a failed try of this exchange, for `reason`; otherwise
    because the previous exchange gave up and its reply may still come.
    """

    command: Command
    retry: bool
    reason: FaultKind | None


@dataclass(frozen=True)
class ExchangeFailed:
    """The exchange gave up. `reason` is TIMEOUT, GARBLED, REJECTED or RESET; `last_line` the evidence."""

    command: Command
    reason: FaultKind
    tries: int
    last_line: Line | None


Event = ReplyReceived | Transmit | AwaitQuiet | LinkFault | ResetSeen | Resync | ExchangeFailed


class _Then(Enum):
    """What a drain leads to once the line is quiet."""

    SEND = "send"  # the command
    BARRIER = "barrier"
    FAIL = "fail"  # the exchange fails (a reset mid-run)


class _Needs(Enum):
    """What the next exchange must do before its command is sent."""

    NOTHING = 0
    DRAIN = 1  # a new or reopened transport: whatever the robot printed before is unknown
    RESYNC = 2  # the previous exchange gave up: its reply may still come


def barrier_for(command: Command) -> Command:
    """A harmless query whose reply letter differs from `command`'s."""
    return ReadSpeed() if isinstance(command, ReadVersion) else ReadVersion()


class KheperaLink:
    """The host end of one Khepera II serial link, as a state machine over bytes and timeouts."""

    def __init__(self, retries: int = 3, *, max_line: int = MAX_LINE) -> None:
        if retries < 0:
            raise ValueError("retries must be >= 0")
        self.retries = int(retries)
        self._framer = LineFramer(max_line)
        self._events: deque[Event] = deque()
        self._state = LinkState.IDLE
        self._command: Command | None = None
        self._barrier: Command | None = None
        self._banner_expected = False
        self._failures: list[tuple[FaultKind, Line | None]] = []
        self._noise: tuple[FaultKind, Line | None] = (FaultKind.GARBLED, None)
        self._then = _Then.SEND
        self._needs = _Needs.DRAIN
        self._pending_reset = False  # a banner arrived between exchanges, not yet failed on
        self._flushing_reset = False  # a reset was reported and its banner is being drained

    @property
    def state(self) -> LinkState:
        return self._state

    @property
    def command(self) -> Command | None:
        """The command of the exchange in progress (or of the last one)."""
        return self._command

    # ------------------------------------------------------------------ inputs

    def send(self, command: Command, *, banner_expected: bool = False) -> bytes:
        """Start the exchange of `command`; returns the bytes to write now, possibly none yet.

        `banner_expected`: the robot may be booting (the port was just opened),
        so its banner costs a try instead of failing the exchange.
        """
        if self._state is not LinkState.IDLE:
            assert self._command is not None
            raise LinkUsageError(
                f"cannot send {command.text()!r}: the exchange of {self._command.text()!r} "
                f"has not ended ({self._state})"
            )
        self._command = command
        self._banner_expected = banner_expected
        self._failures = []
        needs, self._needs = self._needs, _Needs.NOTHING
        if self._pending_reset:
            self._pending_reset = False
            if not banner_expected:
                self._drain(_Then.FAIL)  # the reset is reported before anything else is sent
                return b""
            needs = max(needs, _Needs.DRAIN, key=lambda n: n.value)
        if needs is _Needs.RESYNC:
            self._emit(Resync(command, retry=False, reason=None))
            self._drain(_Then.BARRIER)
            return b""
        if needs is _Needs.DRAIN:
            self._drain(_Then.SEND)
            return b""
        return self._transmit(barrier=False)

    def receive_data(self, data: bytes) -> None:
        """Bytes read from the robot; each complete line is judged in the state it arrives in."""
        for item in self._framer.feed(data):
            self._on_line(item)

    def timeout(self) -> None:
        """The armed wait is over: the reply deadline after `Transmit`, the quiet time after `AwaitQuiet`."""
        state = self._state
        if state is LinkState.IDLE:
            raise LinkUsageError("timeout() with no exchange in progress: nothing was being waited for")
        command = self._current()
        if state is LinkState.DRAINING:
            self._end_drain()
            if self._then is _Then.SEND:
                self._emit_transmit(barrier=False)
            elif self._then is _Then.BARRIER:
                self._emit_transmit(barrier=True)
            else:
                self._give_up(FaultKind.RESET, self._failures[-1][1] if self._failures else None)
        elif state is LinkState.LISTENING:
            self._end_drain()
            self._try_failed(*self._noise, quiet=True)
        elif state is LinkState.AWAITING_REPLY:
            self._emit(LinkFault(FaultKind.TIMEOUT, f"no reply to {command.text()!r}"))
            self._try_failed(FaultKind.TIMEOUT, None)
        else:
            assert self._barrier is not None
            self._emit(
                LinkFault(
                    FaultKind.TIMEOUT,
                    f"no reply to the barrier {self._barrier.text()!r} before resending {command.text()!r}",
                )
            )
            self._try_failed(FaultKind.TIMEOUT, None)

    def reconnected(self) -> None:
        """The transport failed and was reopened: a partial line and every reply in flight are gone."""
        self._framer.reset()
        if self._state is LinkState.IDLE:
            if self._needs is _Needs.NOTHING:
                self._needs = _Needs.DRAIN
            return
        if self._state is LinkState.DRAINING and self._then is _Then.FAIL:
            self._end_drain()
            self._give_up(FaultKind.RESET, None)
            return
        self._flushing_reset = False
        self._try_failed(FaultKind.LOST, None)

    def abandon(self) -> None:
        """The caller stopped waiting half-way (an interrupt): forget the exchange; the next resyncs first."""
        if self._state is LinkState.IDLE:
            return
        self._state = LinkState.IDLE
        self._flushing_reset = False
        self._needs = _Needs.RESYNC
        self._events.clear()

    def next_event(self) -> Event | _NeedData:
        return self._events.popleft() if self._events else NEED_DATA

    # ------------------------------------------------------------------ lines

    def _on_line(self, item: str | FramingError) -> None:
        state = self._state
        if isinstance(item, str) and is_banner(item):
            self._on_banner(item)
        elif state is LinkState.IDLE:
            shown = repr(item) if isinstance(item, str) else str(item)
            self._emit(LinkFault(FaultKind.STRAY, shown, _raw(item)))
        elif state in (LinkState.AWAITING_REPLY, LinkState.LISTENING):
            self._on_reply_line(item)
        elif state is LinkState.AWAITING_BARRIER and isinstance(item, str):
            assert self._barrier is not None
            try:
                parse_reply(item, self._barrier)
            except ProtocolError:
                return  # a late reply to an earlier try: exactly what the barrier removes
            self._drain(_Then.SEND)
        # DRAINING, or noise while awaiting the barrier: discarded.

    def _on_reply_line(self, item: str | FramingError) -> None:
        command = self._current()
        if isinstance(item, FramingError):
            self._on_noise(FaultKind.GARBLED, str(item), _raw(item))
            return
        try:
            reply = parse_reply(item, command)
        except (CommandNotFound, RobotError):
            self._emit(LinkFault(FaultKind.REJECTED, f"{command.text()!r} -> {item!r}", item))
            self._try_failed(FaultKind.REJECTED, item)
        except UnexpectedReply as exc:
            self._emit(LinkFault(FaultKind.OUT_OF_STEP, str(exc), item))
            self._try_failed(FaultKind.OUT_OF_STEP, item)
        except MalformedReply as exc:
            self._on_noise(FaultKind.GARBLED, str(exc), item)
        else:
            self._state = LinkState.IDLE
            self._emit(ReplyReceived(command, reply))

    def _on_noise(self, kind: FaultKind, detail: str, line: Line | None) -> None:
        """A line that is no reply: report it, and listen on until quiet (the reply may still come)."""
        self._emit(LinkFault(kind, detail, line))
        self._noise = (kind, line)
        if self._state is LinkState.AWAITING_REPLY:
            self._state = LinkState.LISTENING
            self._emit(AwaitQuiet())

    def _on_banner(self, line: str) -> None:
        if self._flushing_reset:
            return  # more of the banner of a reset already reported
        self._flushing_reset = True
        self._emit(ResetSeen(line))
        state = self._state
        if state is LinkState.IDLE:
            self._pending_reset = True
        elif not self._banner_expected:
            self._failures.append((FaultKind.RESET, line))
            self._drain(_Then.FAIL)
        elif state is not LinkState.DRAINING:
            self._try_failed(FaultKind.RESET, line)
        # banner_expected while draining: the drain flushes it and goes on as planned.

    # ------------------------------------------------------------------ decisions

    def _try_failed(self, kind: FaultKind, line: Line | None, *, quiet: bool = False) -> None:
        """Resync and resend, or give up once every try is spent. `quiet`: the line was just drained."""
        self._failures.append((kind, line))
        if len(self._failures) > self.retries:
            reason, evidence = self._verdict()
            self._give_up(reason, evidence)
            return
        self._emit(Resync(self._current(), retry=True, reason=kind))
        if quiet:
            self._emit_transmit(barrier=True)
        else:
            self._drain(_Then.BARRIER)

    def _verdict(self) -> tuple[FaultKind, Line | None]:
        """Why the exchange failed, from all its tries: what the operator should check follows from it."""
        last_kind, last_line = self._failures[-1]
        if last_kind is FaultKind.REJECTED:
            return FaultKind.REJECTED, last_line
        if all(kind in (FaultKind.TIMEOUT, FaultKind.LOST) for kind, _ in self._failures):
            return FaultKind.TIMEOUT, None
        seen = next((line for _, line in reversed(self._failures) if line is not None), None)
        return FaultKind.GARBLED, seen

    def _give_up(self, reason: FaultKind, evidence: Line | None) -> None:
        self._state = LinkState.IDLE
        # After a reset the robot's queue is empty and its banner drained: nothing can come late.
        self._needs = _Needs.NOTHING if reason is FaultKind.RESET else _Needs.RESYNC
        self._emit(ExchangeFailed(self._current(), reason, len(self._failures), evidence))

    # ------------------------------------------------------------------ transitions

    def _current(self) -> Command:
        assert self._command is not None
        return self._command

    def _drain(self, then: _Then) -> None:
        self._state = LinkState.DRAINING
        self._then = then
        self._emit(AwaitQuiet())

    def _end_drain(self) -> None:
        self._framer.reset()  # a partial line left when the line went quiet is noise
        self._flushing_reset = False

    def _transmit(self, *, barrier: bool) -> bytes:
        command = self._current()
        if barrier:
            self._barrier = barrier_for(command)
            self._state = LinkState.AWAITING_BARRIER
            return encode_command(self._barrier)
        self._state = LinkState.AWAITING_REPLY
        return encode_command(command)

    def _emit_transmit(self, *, barrier: bool) -> None:
        data = self._transmit(barrier=barrier)
        sent = self._barrier if barrier else self._command
        assert sent is not None
        self._emit(Transmit(data, sent, barrier))

    def _emit(self, event: Event) -> None:
        self._events.append(event)


def _raw(item: str | FramingError) -> Line | None:
    if isinstance(item, str):
        return item
    return getattr(item, "raw", None)
