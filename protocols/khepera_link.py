"""The Khepera II link as a sans-I/O state machine: which line answers which command, and what if none does.

`KheperaLink` holds every decision the host side of the link makes and none of
its I/O (the h11 model). The caller -- drivers/khepera.py with a serial port
and a clock, or a test with plain bytes -- gives it these inputs:

- `send(command)`: start an exchange; returns the command's bytes to write now,
  or nothing yet when the link must first drain or send a barrier (the
  command's bytes then come as a `Transmit` event);
- `receive_data(data)`: bytes read from the robot;
- `timeout()`: the wait the connection asked for is over -- after a `Transmit`,
  the reply deadline passed without its reply; after an `AwaitQuiet`, no byte
  arrived for the quiet time (or the drain's own limit was reached);
- `reconnected()`: the transport failed and was reopened (bytes in flight are
  gone); `abandon()`: the caller stops an exchange half-way (an interrupt);

and takes events from `next_event()` until the exchange ends with
`ReplyReceived` or `ExchangeFailed`. `NEED_DATA` means "read, or call
`timeout()` once the armed wait is over".

The rules, and why they hold:

- **Pairing in order.** The robot answers every line it receives, in order, at
  most once. The connection keeps the writes not yet answered (the
  *outstanding* list, with the reply letter each expects) and pairs every
  arriving reply with the *earliest* outstanding write of its letter; that
  write and every earlier one are then settled, since the robot answers in
  order (a refusal, `Command not found` or `z,...`, settles the earliest one).
  A settled write never produces a later reply, so a reply paired with the
  command just sent is its answer. A reply paired with an earlier write -- the
  late answer to a try that timed out -- is discarded and the wait goes on.
- **A command never goes out while an earlier write with its reply letter is
  outstanding**: first a *barrier* is sent, a harmless query (B, E or H) whose
  reply letter is not outstanding, and its answer settles the whole list; then
  the command. So a late reply to a failed try can never be taken for the answer
  to its resend, nor a late reply of an exchange that gave up for the next one's.
  Every command is absolute, so a resend is safe.
- **Noise does not end the wait.** A line that is no reply (non-ASCII bytes,
  over-long, not of a reply's shape, a reply to nothing sent) may precede the
  answer, so the connection listens on until the line is quiet, and a reply in
  that time is still accepted. Only then does the try count as failed.
- **Retry or give up.** A failed try (no reply in time, noise and then silence,
  a refusal, a damaged reply) is followed by a drain until quiet, the barrier if
  needed, and a resend; after `retries` resends the exchange gives up
  (`ExchangeFailed`, with the reason the operator's message follows from).
- **The ROM's banner** means the robot was reset (counters zeroed, motors
  stopped, its queue forgotten). During an exchange that expects it
  (`banner_expected`: the first B after opening the port) it costs a try;
  otherwise it is reported (`ResetSeen`), the rest of the banner is drained and
  the exchange fails with reason `RESET`. A banner between exchanges makes the
  next exchange fail so, without sending its command: the caller must learn of
  the reset before it drives on.
- Lines between exchanges are stale (`STRAY` faults), and a new or reopened
  link drains before its first command.

Breaking the connection's own rules (a second `send` before the first exchange
ended, a `timeout` with nothing armed) raises `LinkUsageError` at once; faults
of the far end are events, since the connection recovers from them.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from enum import Enum, StrEnum

from protocols.khepera import (
    COMMAND_NOT_FOUND,
    MAX_LINE,
    Command,
    CommandNotFound,
    FramingError,
    LineFramer,
    ProtocolError,
    ReadCounters,
    ReadSpeed,
    ReadVersion,
    Reply,
    RobotError,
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
    OUT_OF_STEP = "out_of_step"  # a well-formed reply to another command (a late one, or to none sent)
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
class Retry:
    """A try of `command` failed for `reason`; try number `attempt` follows (after a drain)."""

    command: Command
    attempt: int
    reason: FaultKind


@dataclass(frozen=True)
class ExchangeFailed:
    """The exchange gave up. `reason` is TIMEOUT, GARBLED, REJECTED or RESET; `last_line` the evidence.

    `heard`: the last line received during the exchange, whatever it was (a
    drained one too), for the operator's message: a silent robot and a port that
    says it is busy both end in TIMEOUT.
    """

    command: Command
    reason: FaultKind
    tries: int
    last_line: Line | None
    heard: Line | None = None


Event = ReplyReceived | Transmit | AwaitQuiet | LinkFault | ResetSeen | Retry | ExchangeFailed


class _Then(Enum):
    """What a drain leads to once the line is quiet."""

    PROCEED = "proceed"  # the command, or a barrier first
    FAIL = "fail"  # the exchange fails (a reset mid-run)


# Harmless queries every firmware answers, in order of preference as barriers.
_BARRIERS: tuple[Command, ...] = (ReadVersion(), ReadSpeed(), ReadCounters())
# A write further back than this many writes is taken as lost: bounds the list on a dead line.
MAX_OUTSTANDING = 32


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
        self._banner_expected = False
        self._failures: list[tuple[FaultKind, Line | None]] = []
        self._heard: Line | None = None
        self._noise: tuple[FaultKind, Line | None] = (FaultKind.GARBLED, None)
        self._then = _Then.PROCEED
        # Writes not yet answered, oldest first: (write number, reply letter expected).
        self._outstanding: list[tuple[int, str]] = []
        self._writes = 0
        self._awaited = -1  # the write number whose reply the current wait is for
        self._last_write: Command = ReadVersion()  # what that write was: the command or a barrier
        self._drain_first = True  # a new link: what the robot printed before is unknown
        self._pending_reset = False  # a banner arrived between exchanges, not yet failed on
        self._flushing_reset = False  # a reset was reported and its banner is being drained

    @property
    def state(self) -> LinkState:
        return self._state

    @property
    def command(self) -> Command | None:
        """The command of the exchange in progress (or of the last one)."""
        return self._command

    @property
    def outstanding(self) -> tuple[str, ...]:
        """The reply letters of the writes that may still be answered, oldest first."""
        return tuple(letter for _, letter in self._outstanding)

    # ------------------------------------------------------------------ inputs

    def send(self, command: Command, *, banner_expected: bool = False) -> bytes:
        """Start the exchange of `command`; returns its bytes to write now, or b"" if they come later.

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
        self._heard = None
        if self._pending_reset:
            self._pending_reset = False
            if not banner_expected:
                self._drain(_Then.FAIL)  # the reset is reported before anything else is sent
                return b""
            self._drain_first = True
        if self._drain_first:
            self._drain_first = False
            self._drain(_Then.PROCEED)
            return b""
        data, barrier = self._next_write()
        if barrier:
            self._emit(Transmit(data, self._last_write, True))
            return b""
        return data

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
            if self._then is _Then.PROCEED:
                self._proceed()
            else:
                self._give_up(FaultKind.RESET, self._failures[-1][1] if self._failures else None)
        elif state is LinkState.LISTENING:
            self._end_drain()
            self._try_failed(*self._noise, quiet=True)
        elif state is LinkState.AWAITING_REPLY:
            self._emit(LinkFault(FaultKind.TIMEOUT, f"no reply to {command.text()!r}"))
            self._try_failed(FaultKind.TIMEOUT, None)
        else:
            self._emit(
                LinkFault(
                    FaultKind.TIMEOUT,
                    f"no reply to the barrier {self._last_write.text()!r} sent before {command.text()!r}",
                )
            )
            self._try_failed(FaultKind.TIMEOUT, None)

    def reconnected(self) -> None:
        """The transport failed and was reopened: a partial line and every reply in flight are gone."""
        self._framer.reset()
        if self._state is LinkState.IDLE:
            self._drain_first = True
            return
        if self._state is LinkState.DRAINING and self._then is _Then.FAIL:
            self._end_drain()
            self._give_up(FaultKind.RESET, None)
            return
        self._flushing_reset = False
        self._try_failed(FaultKind.LOST, None)

    def abandon(self) -> None:
        """The caller stopped waiting half-way (an interrupt): the exchange ends, its writes outstanding."""
        if self._state is LinkState.IDLE:
            return
        self._state = LinkState.IDLE
        self._flushing_reset = False
        # Its pending events go with it, but a reset seen must still reach the caller.
        self._events = deque(e for e in self._events if isinstance(e, ResetSeen))

    def next_event(self) -> Event | _NeedData:
        return self._events.popleft() if self._events else NEED_DATA

    # ------------------------------------------------------------------ lines

    def _on_line(self, item: str | FramingError) -> None:
        if self._state is not LinkState.IDLE:
            self._heard = _raw(item)
        if isinstance(item, str) and is_banner(item):
            self._on_banner(item)
            return
        paired = self._pair(item)
        state = self._state
        if state is LinkState.IDLE:
            if self._flushing_reset:
                return  # the rest of a banner that arrived between exchanges
            shown = repr(item) if isinstance(item, str) else str(item)
            self._emit(LinkFault(FaultKind.STRAY, shown, _raw(item)))
        elif state in (LinkState.AWAITING_REPLY, LinkState.LISTENING):
            self._on_reply_line(item, paired)
        elif state is LinkState.AWAITING_BARRIER and paired == self._awaited:
            self._proceed()  # the barrier is answered: nothing sent before it can still come
        # Otherwise (draining, or a line before the barrier's answer): discarded, once paired.

    def _pair(self, item: str | FramingError) -> int | None:
        """The write `item` answers, settling it and every earlier one; None when it answers none we know."""
        if isinstance(item, FramingError):
            return None  # noise answers nothing for sure
        if item == COMMAND_NOT_FOUND or item == "z" or item.startswith("z,"):
            index = 0 if self._outstanding else None  # a refusal of some write: the earliest is settled
        else:
            letter = _reply_letter(item)
            index = next((i for i, (_, expected) in enumerate(self._outstanding) if expected == letter), None)
        if index is None:
            return None
        number = self._outstanding[index][0]
        del self._outstanding[: index + 1]
        return number

    def _on_reply_line(self, item: str | FramingError, paired: int | None) -> None:
        command = self._current()
        if paired == self._awaited:
            assert isinstance(item, str)
            try:
                reply = parse_reply(item, command)
            except (CommandNotFound, RobotError):
                self._emit(LinkFault(FaultKind.REJECTED, f"{command.text()!r} -> {item!r}", item))
                self._try_failed(FaultKind.REJECTED, item)
            except ProtocolError as exc:  # the answer, damaged: nothing more of it can come
                self._emit(LinkFault(FaultKind.GARBLED, str(exc), item))
                self._try_failed(FaultKind.GARBLED, item)
            else:
                self._state = LinkState.IDLE
                self._emit(ReplyReceived(command, reply))
        elif paired is not None:
            self._emit(LinkFault(FaultKind.OUT_OF_STEP, f"late reply {item!r} to an earlier command", item))
        elif isinstance(item, FramingError):
            self._on_noise(FaultKind.GARBLED, str(item), _raw(item))
        elif _reply_letter(item) is not None:
            self._on_noise(FaultKind.OUT_OF_STEP, f"{item!r} answers no command sent", item)
        else:
            self._on_noise(FaultKind.GARBLED, f"not a reply: {item!r}", item)

    def _on_noise(self, kind: FaultKind, detail: str, line: Line | None) -> None:
        """A line that is no reply: report it, and listen on until quiet (the reply may still come)."""
        self._emit(LinkFault(kind, detail, line))
        self._noise = (kind, line)
        if self._state is LinkState.AWAITING_REPLY:
            self._state = LinkState.LISTENING
            self._emit(AwaitQuiet())

    def _on_banner(self, line: str) -> None:
        self._outstanding.clear()  # the robot forgot its queue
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
        """Drain and resend, or give up once every try is spent. `quiet`: the line was just drained."""
        self._failures.append((kind, line))
        if len(self._failures) > self.retries:
            reason, evidence = self._verdict()
            self._give_up(reason, evidence)
            return
        self._emit(Retry(self._current(), len(self._failures) + 1, kind))
        if quiet:
            self._proceed()
        else:
            self._drain(_Then.PROCEED)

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
        self._emit(ExchangeFailed(self._current(), reason, len(self._failures), evidence, self._heard))

    def _choose_barrier(self) -> Command:
        """A barrier whose reply letter is not outstanding, so that its answer can only be its own.

        If every candidate's letter is outstanding (a line silent through several
        barriers), the one whose earliest outstanding write is the most recent:
        an answer paired with that write settles the most of the list.
        """
        command = self._current()
        candidates = [b for b in _BARRIERS if b.letter != command.letter]
        letters = self.outstanding
        free = [b for b in candidates if b.reply_letter not in letters]
        if free:
            return free[0]
        return max(candidates, key=lambda b: letters.index(b.reply_letter))

    # ------------------------------------------------------------------ transitions

    def _current(self) -> Command:
        assert self._command is not None
        return self._command

    def _next_write(self) -> tuple[bytes, bool]:
        """The command, or a barrier first if an earlier write with its reply letter may still be answered."""
        command = self._current()
        barrier = command.reply_letter in self.outstanding
        sent = self._choose_barrier() if barrier else command
        self._writes += 1
        self._awaited = self._writes
        self._outstanding.append((self._writes, sent.reply_letter))
        del self._outstanding[:-MAX_OUTSTANDING]
        self._last_write = sent
        self._state = LinkState.AWAITING_BARRIER if barrier else LinkState.AWAITING_REPLY
        return encode_command(sent), barrier

    def _proceed(self) -> None:
        data, barrier = self._next_write()
        self._emit(Transmit(data, self._last_write, barrier))

    def _drain(self, then: _Then) -> None:
        self._state = LinkState.DRAINING
        self._then = then
        self._emit(AwaitQuiet())

    def _end_drain(self) -> None:
        self._framer.reset()  # a partial line left when the line went quiet is noise
        self._flushing_reset = False

    def _emit(self, event: Event) -> None:
        self._events.append(event)


def _reply_letter(line: str) -> str | None:
    """The echo letter of a reply-shaped line (`h,1,2`, `d`), or None."""
    head = line.split(",", 1)[0]
    return head if len(head) == 1 and "a" <= head <= "y" else None


def _raw(item: str | FramingError) -> Line | None:
    if isinstance(item, str):
        return item
    return getattr(item, "raw", None)
