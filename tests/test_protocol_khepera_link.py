"""protocols.khepera_link: the link's state machine driven with plain bytes and explicit timeouts.

No port, thread or clock: each test feeds the bytes a robot would send and says
when a wait is over, and checks the exact bytes the connection asks to write
and the events it reports. The last tests run the machine against a sequential
robot model with random delays, drops and noise (hypothesis) and check the one
property that matters most: a reply accepted is always the answer to the last
copy of the command that was sent.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocols.khepera import (
    Ack,
    Command,
    Counters,
    ProtocolError,
    ReadCounters,
    ReadSpeed,
    ReadVersion,
    SetSpeed,
    Version,
    WheelSpeeds,
)
from protocols.khepera_link import (
    NEED_DATA,
    AwaitQuiet,
    Event,
    ExchangeFailed,
    FaultKind,
    KheperaLink,
    LinkFault,
    LinkState,
    LinkUsageError,
    ReplyReceived,
    ResetSeen,
    Retry,
    Transmit,
)

NOISE = b"\xf3\x9a\xff\x81\r\n"
BANNER = b"ROM of minirobot KHEPERA II version 5.01\r\nK-Team S.A., serial protocol ready\r\n"


def events(link: KheperaLink) -> list[Event]:
    out = []
    while (event := link.next_event()) is not NEED_DATA:
        out.append(event)
    return out


def kinds(evs: Iterable[Event]) -> list[str]:
    """A compact trace: event names, with what was transmitted and the fault kinds."""
    trace = []
    for e in evs:
        if isinstance(e, Transmit):
            trace.append(f"tx {e.data!r}" + (" barrier" if e.barrier else ""))
        elif isinstance(e, LinkFault):
            trace.append(f"fault {e.kind}")
        elif isinstance(e, Retry):
            trace.append(f"retry {e.reason}")
        else:
            trace.append(type(e).__name__)
    return trace


def opened(retries: int = 3) -> KheperaLink:
    """A link past its opening B (drain, B, b): in step, nothing pending."""
    link = KheperaLink(retries)
    assert link.send(ReadVersion(), banner_expected=True) == b""  # a new link drains first
    assert kinds(events(link)) == ["AwaitQuiet"]
    link.timeout()
    assert kinds(events(link)) == ["tx b'B\\n'"]
    link.receive_data(b"b,5.01,5.00\r\n")
    assert events(link) == [ReplyReceived(ReadVersion(), Version("5.01", "5.00"))]
    assert link.state is LinkState.IDLE
    return link


# ----------------------------------------------------------------------------- pairing


def test_a_reply_is_paired_with_its_command_whatever_the_chunks() -> None:
    link = opened()
    assert link.send(ReadCounters()) == b"H\n"
    for chunk in (b"h,12", b"0,-"):  # split anywhere
        link.receive_data(chunk)
        assert events(link) == []
    link.receive_data(b"4\r")
    assert events(link) == [ReplyReceived(ReadCounters(), Counters(120, -4))]
    link.receive_data(b"\n")  # the LF of a CRLF split across two reads is no stray line
    assert events(link) == []
    assert link.send(SetSpeed(10, -10)) == b"D,10,-10\n"
    link.receive_data(b"d\r\n")
    assert events(link) == [ReplyReceived(SetSpeed(10, -10), Ack("D"))]


def test_lines_between_exchanges_are_stray() -> None:
    link = opened()
    link.receive_data(b"h,999,999\r\n")
    assert link.send(ReadCounters()) == b"H\n"  # a stray line does not delay the command
    link.receive_data(b"h,1,2\r\n")
    evs = events(link)
    assert kinds(evs) == ["fault stray", "ReplyReceived"]
    assert isinstance(evs[1], ReplyReceived) and evs[1].reply == Counters(1, 2)


def test_usage_errors_are_raised_at_once() -> None:
    link = opened()
    with pytest.raises(LinkUsageError, match="nothing was being waited for"):
        link.timeout()
    link.send(ReadCounters())
    with pytest.raises(LinkUsageError, match=r"cannot send 'B'.*'H' has not ended"):
        link.send(ReadVersion())
    assert isinstance(LinkUsageError("x"), ProtocolError)


# ----------------------------------------------------------------------------- noise


def test_a_reply_right_after_a_noise_line_is_the_answer() -> None:
    link = opened()
    assert link.send(ReadCounters()) == b"H\n"
    link.receive_data(NOISE + b"h,5,6\r\n")
    evs = events(link)
    assert kinds(evs) == ["fault garbled", "AwaitQuiet", "ReplyReceived"]
    assert isinstance(evs[-1], ReplyReceived) and evs[-1].reply == Counters(5, 6)
    # ... also when the reply comes in a later read, before the line goes quiet.
    assert link.send(ReadCounters()) == b"H\n"
    link.receive_data(b"#%&not a reply\r\n")  # printable noise is noise too
    assert kinds(events(link)) == ["fault garbled", "AwaitQuiet"]
    link.receive_data(b"h,7,8\r\n")
    assert events(link) == [ReplyReceived(ReadCounters(), Counters(7, 8))]


def test_noise_before_every_reply_never_costs_a_resync() -> None:
    link = opened()
    for n in range(20):
        assert link.send(ReadCounters()) == b"H\n"
        link.receive_data(NOISE + f"h,{n},{-n}\r\n".encode())
        evs = events(link)
        assert not any(isinstance(e, Retry | ExchangeFailed) for e in evs)
        assert evs[-1] == ReplyReceived(ReadCounters(), Counters(n, -n))


def test_noise_then_silence_fails_the_try_and_sends_the_barrier_at_once() -> None:
    link = opened()
    link.send(ReadCounters())
    link.receive_data(b"h,1\xb7,2\r\n")  # the reply itself, garbled
    assert kinds(events(link)) == ["fault garbled", "AwaitQuiet"]
    link.timeout()  # quiet: that was the reply; the listening was the drain
    # The garbled line cannot be told from an answer, so the H may still be answered: barrier.
    assert kinds(events(link)) == ["retry garbled", "tx b'B\\n' barrier"]
    link.receive_data(b"b,5.01,5.00\r\n")
    assert kinds(events(link)) == ["tx b'H\\n'"]
    link.receive_data(b"h,1,2\r\n")
    assert events(link) == [ReplyReceived(ReadCounters(), Counters(1, 2))]


def test_an_over_long_line_is_noise_and_the_buffer_stays_bounded() -> None:
    link = opened()
    link.send(ReadCounters())
    link.receive_data(b"7" * 10_000)
    assert events(link) == []
    link.receive_data(b"\r\nh,3,4\r\n")
    evs = events(link)
    assert kinds(evs) == ["fault garbled", "AwaitQuiet", "ReplyReceived"]
    assert isinstance(evs[0], LinkFault) and "longer than" in evs[0].detail


# ----------------------------------------------------------------------------- pairing in order, the barrier


def test_a_reply_to_no_command_sent_is_out_of_step_and_costs_a_barrier() -> None:
    link = opened()
    link.send(ReadCounters())
    link.receive_data(b"d\r\n")  # nothing outstanding expects a d
    evs = events(link)
    assert kinds(evs) == ["fault out_of_step", "AwaitQuiet"]  # the H may still be answered
    link.timeout()
    evs = events(link)
    assert kinds(evs) == ["retry out_of_step", "tx b'B\\n' barrier"]
    assert evs[0] == Retry(ReadCounters(), 2, FaultKind.OUT_OF_STEP)
    assert link.outstanding == ("h", "b")
    link.receive_data(b"b,5.01,5.00\r\n")  # the barrier's answer settles the H before it
    assert kinds(events(link)) == ["tx b'H\\n'"]
    link.receive_data(b"h,9,9\r\n")
    assert events(link) == [ReplyReceived(ReadCounters(), Counters(9, 9))]
    assert link.outstanding == ()


def test_a_late_reply_to_a_failed_try_is_never_taken_for_its_resend() -> None:
    link = opened()
    link.send(ReadCounters())
    link.timeout()  # the robot is busy: no reply in time
    assert kinds(events(link)) == ["fault timeout", "retry timeout", "AwaitQuiet"]
    link.timeout()
    # An h may still come, so the resend waits for a barrier's answer.
    assert kinds(events(link)) == ["tx b'B\\n' barrier"]
    link.receive_data(b"h,111,111\r\n")  # the first H's answer, late: paired with it, discarded
    assert kinds(events(link)) == []
    assert link.outstanding == ("b",)
    link.receive_data(b"b,5.01,5.00\r\n")
    assert kinds(events(link)) == ["tx b'H\\n'"]
    link.receive_data(b"h,222,222\r\n")
    assert events(link) == [ReplyReceived(ReadCounters(), Counters(222, 222))]


def test_a_late_reply_while_awaiting_the_command_is_discarded_and_the_wait_goes_on() -> None:
    link = opened(retries=0)
    link.send(SetSpeed(5, 5))
    link.timeout()
    assert kinds(events(link)) == ["fault timeout", "ExchangeFailed"]
    # The D may still be answered, but an H can go at once: no h is outstanding.
    assert link.send(ReadCounters()) == b"H\n"
    link.receive_data(b"d\r\nh,4,4\r\n")
    evs = events(link)
    assert kinds(evs) == ["fault out_of_step", "ReplyReceived"]
    assert isinstance(evs[0], LinkFault) and "late reply 'd'" in evs[0].detail
    assert evs[1] == ReplyReceived(ReadCounters(), Counters(4, 4))


def test_barriers_rotate_so_that_each_answer_can_only_be_its_own() -> None:
    link = opened()
    link.send(ReadCounters())
    link.timeout()
    link.timeout()  # drained
    link.timeout()  # the barrier B was not answered either: the robot is stalled
    assert kinds(events(link))[-4:] == ["tx b'B\\n' barrier", "fault timeout", "retry timeout", "AwaitQuiet"]
    link.timeout()
    # An h and a b may still come: the next barrier is E.
    assert kinds(events(link)) == ["tx b'E\\n' barrier"]
    assert link.outstanding == ("h", "b", "e")
    link.receive_data(b"h,111,111\r\nb,5.01,5.00\r\n")  # the stalled robot catches up
    assert events(link) == []
    link.receive_data(b"e,0,0\r\n")
    assert kinds(events(link)) == ["tx b'H\\n'"]
    link.receive_data(b"h,333,333\r\n")
    assert events(link) == [ReplyReceived(ReadCounters(), Counters(333, 333))]


def test_the_first_barrier_for_b_is_e() -> None:
    link = opened()
    link.send(ReadVersion())
    link.timeout()
    link.timeout()
    assert kinds(events(link))[-1] == "tx b'E\\n' barrier"
    link.receive_data(b"b,5.01,5.00\r\n")  # the late answer to the first B
    assert events(link) == []
    link.receive_data(b"e,0,0\r\n")
    assert kinds(events(link)) == ["tx b'B\\n'"]


def test_a_refused_barrier_still_settles_what_was_sent_before_it() -> None:
    link = opened()
    link.send(ReadCounters())
    link.timeout()
    link.timeout()
    events(link)
    link.receive_data(b"h,1,1\r\nCommand not found\r\n")  # a firmware without B, say
    assert kinds(events(link)) == ["tx b'H\\n'"]


# ----------------------------------------------------------------------------- giving up


def test_silence_gives_up_after_the_retries_with_a_barrier_before_each() -> None:
    link = KheperaLink(retries=3)
    link.send(ReadVersion(), banner_expected=True)
    sent = []
    for _ in range(30):
        evs = events(link)
        sent += [e.data for e in evs if isinstance(e, Transmit)]
        if any(isinstance(e, ExchangeFailed) for e in evs):
            break
        link.timeout()
    # The command is resent only once a barrier is answered: never, here. Barrier letters
    # are chosen not outstanding while one is free, then the one whose answer settles most.
    assert sent == [b"B\n", b"E\n", b"H\n", b"H\n"]
    assert evs[-1] == ExchangeFailed(ReadVersion(), FaultKind.TIMEOUT, 4, None)
    assert link.state is LinkState.IDLE


def test_a_failed_exchange_says_what_was_last_heard() -> None:
    link = opened(retries=0)
    link.send(ReadCounters())
    link.timeout()
    assert events(link)[-1] == ExchangeFailed(ReadCounters(), FaultKind.TIMEOUT, 1, None, None)
    link.send(SetSpeed(0, 0))
    link.receive_data(b"Port already in use\r\n")  # what ser2net says when taken, say
    link.timeout()
    failed = events(link)[-1]
    assert isinstance(failed, ExchangeFailed) and failed.heard == "Port already in use"
    link.send(SetSpeed(0, 0))
    link.timeout()
    (last,) = [e for e in events(link) if isinstance(e, ExchangeFailed)]
    assert last.heard is None  # each exchange tells its own


@pytest.mark.parametrize(
    ("answer", "reason", "evidence"),
    [
        (NOISE, FaultKind.GARBLED, NOISE[:-2]),
        (b"h,1\r\n", FaultKind.GARBLED, "h,1"),  # damaged: a value missing
        (b"Command not found\r\n", FaultKind.REJECTED, "Command not found"),
        (b"z,Protocol error\r\n", FaultKind.REJECTED, "z,Protocol error"),
        (b"k,1,0,0,0,0,12\r\n", FaultKind.OUT_OF_STEP, "k,1,0,0,0,0,12"),
    ],
)
def test_the_verdict_names_what_went_wrong(answer: bytes, reason: FaultKind, evidence: object) -> None:
    link = opened(retries=2)
    link.send(ReadCounters())
    failed = None
    faults = []
    for _ in range(30):
        state = link.state
        if state in (LinkState.AWAITING_REPLY, LinkState.AWAITING_BARRIER):
            # The robot answers every H with `answer`, the barrier correctly.
            link.receive_data(b"b,5.01,5.00\r\n" if state is LinkState.AWAITING_BARRIER else answer)
        else:
            link.timeout()
        evs = events(link)
        faults += [e.kind for e in evs if isinstance(e, LinkFault)]
        failed = next((e for e in evs if isinstance(e, ExchangeFailed)), None)
        if failed:
            break
    assert faults == [reason] * 3
    # A reply to no command sent is out of step; giving up, it reads as "unreadable or out of step".
    verdict = FaultKind.GARBLED if reason is FaultKind.OUT_OF_STEP else reason
    assert failed == ExchangeFailed(ReadCounters(), verdict, 3, evidence, heard=evidence)


def test_an_abandoned_exchange_leaves_its_write_outstanding() -> None:
    link = opened()
    link.send(ReadCounters())
    link.abandon()  # e.g. Ctrl-C while waiting
    assert link.state is LinkState.IDLE and events(link) == []
    assert link.send(SetSpeed(0, 0)) == b"D,0,0\n"  # no d is outstanding: at once
    link.receive_data(b"d\r\n")
    assert kinds(events(link)) == ["ReplyReceived"]
    assert link.send(ReadCounters()) == b"H\n"  # the d settled the abandoned H too


def test_a_reopened_port_costs_a_try() -> None:
    link = opened(retries=1)
    link.send(ReadCounters())
    link.reconnected()
    evs = events(link)
    assert kinds(evs) == ["retry lost", "AwaitQuiet"]
    link.timeout()
    link.reconnected()  # lost again while awaiting the barrier: no try left
    assert events(link)[-1] == ExchangeFailed(ReadCounters(), FaultKind.TIMEOUT, 2, None)
    link.reconnected()  # between exchanges: the next one drains first
    assert link.send(SetSpeed(1, 1)) == b""
    assert kinds(events(link)) == ["AwaitQuiet"]
    link.timeout()
    assert kinds(events(link)) == ["tx b'D,1,1\\n'"]


# ----------------------------------------------------------------------------- the reset banner


def test_banner_mid_exchange_fails_it_once_drained_and_leaves_the_link_in_step() -> None:
    link = opened()
    link.send(ReadCounters())
    link.receive_data(BANNER[:20])
    assert events(link) == []
    link.receive_data(BANNER[20:] + b"ROM of minirobot KHEPERA again\r\n")  # one reset, however many lines
    evs = events(link)
    assert kinds(evs) == ["ResetSeen", "AwaitQuiet"]
    assert isinstance(evs[0], ResetSeen) and evs[0].line.startswith("ROM of minirobot")
    link.timeout()
    (failed,) = events(link)
    assert isinstance(failed, ExchangeFailed) and failed.reason is FaultKind.RESET
    # A reset empties the robot's queue: the next command goes out at once.
    assert link.outstanding == ()
    assert link.send(ReadCounters()) == b"H\n"
    link.receive_data(b"h,7,-5\r\n")
    assert events(link) == [ReplyReceived(ReadCounters(), Counters(7, -5))]


def test_banner_while_awaiting_the_barrier_is_a_reset_too() -> None:
    link = opened()
    link.send(ReadCounters())
    link.timeout()
    link.timeout()
    events(link)
    link.receive_data(BANNER)
    assert kinds(events(link)) == ["ResetSeen", "AwaitQuiet"]
    link.timeout()
    banner = "ROM of minirobot KHEPERA II version 5.01"
    assert events(link)[-1] == ExchangeFailed(
        ReadCounters(), FaultKind.RESET, 2, banner, heard="K-Team S.A., serial protocol ready"
    )


def test_banner_between_exchanges_fails_the_next_one_without_sending_it() -> None:
    link = opened()
    link.receive_data(BANNER)
    assert kinds(events(link)) == ["ResetSeen"]
    assert link.send(SetSpeed(20, 20)) == b""  # the robot restarted: do not drive on blind
    assert kinds(events(link)) == ["AwaitQuiet"]
    link.timeout()
    assert events(link) == [ExchangeFailed(SetSpeed(20, 20), FaultKind.RESET, 0, None)]
    assert link.send(SetSpeed(20, 20)) == b"D,20,20\n"


def test_banner_on_opening_costs_a_try_not_the_exchange() -> None:
    link = KheperaLink(retries=3)
    link.send(ReadVersion(), banner_expected=True)
    link.receive_data(BANNER)  # during the first drain: flushed, nothing else
    assert kinds(events(link)) == ["AwaitQuiet", "ResetSeen"]
    link.timeout()
    assert kinds(events(link)) == ["tx b'B\\n'"]
    link.receive_data(b"ROM of minirobot KHEPERA II\r\nversion 5.01\r\n")  # switched on again
    assert kinds(events(link)) == ["ResetSeen", "retry reset", "AwaitQuiet"]
    link.timeout()
    # The reset emptied the robot's queue: the B goes again without a barrier.
    assert kinds(events(link)) == ["tx b'B\\n'"]
    link.receive_data(b"b,5.01,5.00\r\n")
    assert events(link) == [ReplyReceived(ReadVersion(), Version("5.01", "5.00"))]


# ----------------------------------------------------------------------------- against a robot model


@dataclass
class Fate:
    """What happens to one reply of the modelled robot (delays in steps of the test's clock)."""

    delay: int = 0
    drop: bool = False
    garble: bool = False
    noise_before: bool = False


@dataclass
class SequentialRobot:
    """Answers in order, as the Khepera II does; every H reply carries the number of its command."""

    fates: list[Fate]
    received: list[str] = field(default_factory=list)
    _out: list[tuple[int, bytes]] = field(default_factory=list)
    _free: int = 0
    _buf: bytes = b""

    def receive(self, data: bytes, t: int) -> None:
        self._buf += data
        while b"\n" in self._buf:
            line, self._buf = self._buf.split(b"\n", 1)
            n = len(self.received)
            self.received.append(line.decode())
            fate = self.fates[n % len(self.fates)] if self.fates else Fate()
            reply = {"H": f"h,{n},{n}", "B": "b,5.01,5.00", "E": f"e,{n},{n}"}.get(line.decode()[:1], "d")
            data_out = NOISE[:-2] + bytes([0x8F]) + b"\r\n" if fate.garble else reply.encode() + b"\r\n"
            if fate.noise_before:
                data_out = NOISE + data_out
            self._free = max(self._free, t + 1 + fate.delay)  # never overtakes an earlier reply
            if not fate.drop:
                self._out.append((self._free, data_out))

    def poll(self, t: int) -> bytes:
        due = [d for when, d in self._out if when <= t]
        self._out = [(when, d) for when, d in self._out if when > t]
        return b"".join(due)


REPLY_STEPS = 3  # the reply deadline, in steps after a write
QUIET_STEPS = 1  # a drain ends after a step without bytes


def run_exchange(
    link: KheperaLink, robot: SequentialRobot, command: Command, t: int
) -> tuple[Event, int, int]:
    """Drive one exchange to its end as a driver would; returns (last event, index of last copy sent, t)."""
    last_sent = -1
    deadline = t
    draining = False

    def write(data: bytes) -> None:
        nonlocal deadline, draining
        robot.receive(data, t)
        deadline, draining = t + REPLY_STEPS, False

    data = link.send(command)
    if data:
        write(data)
        last_sent = len(robot.received) - 1
    for _ in range(10_000):
        event = link.next_event()
        if event is NEED_DATA:
            if t >= deadline:
                link.timeout()
                continue
            t += 1
            out = robot.poll(t)
            if out:
                link.receive_data(out)
                if draining:
                    deadline = t + QUIET_STEPS
        elif isinstance(event, Transmit):
            write(event.data)
            if not event.barrier:
                last_sent = len(robot.received) - 1
        elif isinstance(event, AwaitQuiet):
            draining, deadline = True, t + QUIET_STEPS
        elif isinstance(event, ReplyReceived | ExchangeFailed):
            return event, last_sent, t
    raise AssertionError("the exchange never ended")


COMMANDS = [ReadCounters(), ReadSpeed(), ReadVersion(), SetSpeed(1, 1)]
fates = st.builds(
    Fate,
    delay=st.integers(0, 8),
    drop=st.booleans(),
    garble=st.booleans(),
    noise_before=st.booleans(),
)


@settings(max_examples=150, deadline=None)
@given(
    st.lists(fates, min_size=1, max_size=12),
    st.integers(0, 3),
    st.lists(st.sampled_from(COMMANDS), min_size=12, max_size=20),
)
def test_an_accepted_reply_is_always_the_answer_to_the_last_copy_sent(
    fate_list: list[Fate], retries: int, commands: list[Command]
) -> None:
    robot = SequentialRobot(fate_list)
    link = KheperaLink(retries)
    t = 0
    accepted = 0
    for command in commands:
        event, last_sent, t = run_exchange(link, robot, command, t)
        if isinstance(event, ReplyReceived):
            accepted += 1
            assert robot.received[last_sent] == command.text()
            if isinstance(event.reply, Counters | WheelSpeeds):  # replies that say which command they answer
                assert event.reply.left == last_sent, f"took the reply to command {event.reply.left}"
        assert link.state is LinkState.IDLE
    if all(not (f.drop or f.garble) and f.delay < REPLY_STEPS - 1 for f in fate_list):
        assert accepted == len(commands)  # a robot that answers every command in time is always understood


def test_a_clean_robot_costs_exactly_one_line_each_way_per_exchange() -> None:
    robot = SequentialRobot([Fate(noise_before=True), Fate()])
    link = KheperaLink()
    t = 0
    for _ in range(10):
        event, _, t = run_exchange(link, robot, ReadCounters(), t)
        assert isinstance(event, ReplyReceived)
    assert robot.received == ["H"] * 10  # no barrier, no resend
