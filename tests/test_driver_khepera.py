"""drivers.khepera against a scripted peer on a real pseudo-terminal.

The peer answers each line with what the test says, so these tests pin down
the driver's exact bytes and its reaction to each misbehaviour one at a time
(the simulated robot, tests/test_sim_khepera.py, covers the whole robot).
The peer is sequential like the robot: a reply never overtakes an earlier one.
"""

from __future__ import annotations

import contextlib
import heapq
import itertools
import os
import select
import threading
import time
import tty
from collections.abc import Callable
from pathlib import Path

import pytest
import serial
from hypothesis import given
from hypothesis import strategies as st

from drivers.clock import MonotonicClock
from drivers.counters import Int32Unwrapper
from drivers.khepera import KheperaII
from drivers.robot import (
    EncoderReading,
    Robot,
    RobotDisconnected,
    RobotGarbled,
    RobotPortError,
    RobotRejected,
    RobotReset,
    RobotTimeout,
)

pytestmark = pytest.mark.timeout(30)

Answer = Callable[[str], "bytes | list[tuple[float, bytes]] | None"]
FAST = {"reply_timeout": 0.05, "quiet": 0.01, "retries": 2, "reconnect_timeout": 0.3}


class ScriptedPeer:
    """The far end of a pseudo-terminal that answers each received line with `answer(line)`.

    `answer` returns bytes to send at once, a list of (delay, bytes), or None.
    """

    def __init__(self, answer: Answer, link: Path | None = None) -> None:
        self.answer = answer
        self.raw = bytearray()
        self.lines: list[str] = []
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        self.path = os.ttyname(self._slave)
        self._link = link
        if link is not None:
            os.symlink(self.path, link)
            self.path = str(link)
        self._queue: list[tuple[float, int, bytes]] = []
        self._seq = itertools.count()
        self._last_send = 0.0
        self._buf = b""
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def send_later(self, delay: float, data: bytes) -> None:
        t = max(time.monotonic() + delay, self._last_send)
        self._last_send = t
        heapq.heappush(self._queue, (t, next(self._seq), data))

    def hang_up(self) -> None:
        """Close the master: the driver's next read fails with EIO, like a pulled USB adapter."""
        self._stop.set()
        self._thread.join()
        for fd in (self._master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)
        if self._link is not None:
            # The device name goes with the device (as udev's does), so a reopen cannot reach
            # another pseudo-terminal that the kernel hands out under the same number.
            self._link.unlink(missing_ok=True)

    def close(self) -> None:
        if not self._stop.is_set():
            self.hang_up()

    def _run(self) -> None:
        while not self._stop.is_set():
            timeout = 0.01
            if self._queue:
                timeout = max(0.0, min(timeout, self._queue[0][0] - time.monotonic()))
            ready, _, _ = select.select([self._master], [], [], timeout)
            if ready:
                with contextlib.suppress(BlockingIOError, OSError):
                    data = os.read(self._master, 4096)
                    self.raw += data
                    self._buf += data
                    while b"\n" in self._buf:
                        line, self._buf = self._buf.split(b"\n", 1)
                        text = line.decode("latin-1").rstrip("\r")
                        self.lines.append(text)
                        self._reply(self.answer(text))
            while self._queue and self._queue[0][0] <= time.monotonic():
                with contextlib.suppress(OSError):
                    os.write(self._master, heapq.heappop(self._queue)[2])

    def _reply(self, out: bytes | list[tuple[float, bytes]] | None) -> None:
        if out is None:
            return
        for delay, data in [(0.0, out)] if isinstance(out, bytes) else out:
            self.send_later(delay, data)


def robot_like(overrides: dict[str, Callable[[str], object]] | None = None) -> Answer:
    """A well-behaved robot's answers, with per-letter overrides."""
    counters = [0, 0]

    def answer(line: str) -> bytes | list[tuple[float, bytes]] | None:
        letter = line[:1]
        if overrides and letter in overrides:
            out = overrides[letter](line)
            if out != "default":
                return out  # type: ignore[return-value]
        if letter == "B":
            return b"b,5.01,5.00\r\n"
        if letter == "H":
            counters[0] += 7
            counters[1] -= 5
            return f"h,{_wrap(counters[0])},{_wrap(counters[1])}\r\n".encode()
        if letter == "G":
            counters[:] = [int(v) for v in line.split(",")[1:]]
            return b"g\r\n"
        if letter == "E":
            return b"e,3,-3\r\n"
        if letter == "K":
            return b"k,1,0,0,0,0,12\r\n"
        if letter == "N":
            return b"n,1,2,3,4,5,6,7,8\r\n"
        if letter in "DCJLAF":
            return letter.lower().encode() + b"\r\n"
        return b"Command not found\r\n"

    return answer


@pytest.fixture
def peer_factory():
    peers: list[ScriptedPeer] = []

    def make(answer: Answer | None = None) -> ScriptedPeer:
        peer = ScriptedPeer(answer or robot_like())
        peers.append(peer)
        return peer

    yield make
    for p in peers:
        p.close()


# ----------------------------------------------------------------------------- bytes on the wire


def test_exact_bytes_for_a_session_and_stop_on_close(peer_factory) -> None:
    peer = peer_factory()
    robot = KheperaII(peer.path, **FAST)
    assert robot.firmware is not None and robot.firmware.bios == "5.01"
    assert robot.set_speed(10, -10) == (10, -10)
    reading = robot.read_encoders()
    robot.reset_counters()
    robot.set_leds(True, False)
    robot.set_profile(20, 64)
    robot.set_position_targets(100, -100)
    status = robot.motion_status()
    prox = robot.proximity()
    assert robot.read_speed() == (3, -3)
    robot.close()
    robot.close()  # twice is harmless and sends nothing more
    assert bytes(peer.raw) == (
        b"B\nD,10,-10\nH\nG,0,0\nL,0,1\nL,1,0\nJ,20,64,20,64\nC,100,-100\nK\nN\nE\nD,0,0\n"
    )
    assert (reading.left, reading.right) == (7, -5)
    assert status.left.target_reached and not status.right.target_reached
    assert status.right.error == 12
    assert prox == (1, 2, 3, 4, 5, 6, 7, 8)
    assert not robot.is_open


def test_speeds_are_rounded_after_scaling_and_range_checked(peer_factory) -> None:
    peer = peer_factory()
    with KheperaII(peer.path, **FAST) as robot:
        assert robot.set_speed(0.6, -0.4) == (1, 0)  # 0.6 units is not truncated to 0
        assert robot.set_speed(-2.5, 126.6) == (-2, 127)
        with pytest.raises(ValueError, match="outside"):
            robot.set_speed(128, 0)
        with pytest.raises(ValueError, match="finite"):
            robot.set_speed(float("nan"), 0)
    assert peer.lines == ["B", "D,1,0", "D,-2,127", "D,0,0"]


def test_line_settings_are_8n2_at_the_chosen_baud(peer_factory) -> None:
    peer = peer_factory()
    with KheperaII(peer.path, baud=9600, **FAST) as robot:
        port = robot._port
        assert port is not None
        assert (port.baudrate, port.bytesize, port.parity, port.stopbits) == (9600, 8, "N", 2)
        assert not (port.xonxoff or port.rtscts or port.dsrdtr)
        assert port.exclusive is True
    with pytest.raises(ValueError, match="9600"):
        KheperaII(peer.path, baud=12345)


def test_rtscts_turns_on_hardware_flow_control_on_the_real_port(peer_factory) -> None:
    """The K-Team radio base: 9600 baud with RTS/CTS -- set on the tty itself (CRTSCTS), not only
    asked of pyserial."""
    import termios

    peer = peer_factory()
    with KheperaII(peer.path, baud=9600, rtscts=True, **FAST) as robot:
        port = robot._port
        assert port is not None and port.rtscts and not (port.xonxoff or port.dsrdtr)
        assert termios.tcgetattr(port.fileno())[2] & termios.CRTSCTS
        assert robot.read_encoders() is not None
    with KheperaII(peer.path, baud=9600, **FAST) as robot:
        assert not termios.tcgetattr(robot._port.fileno())[2] & termios.CRTSCTS


def test_driver_satisfies_the_robot_protocol(peer_factory) -> None:
    with KheperaII(peer_factory().path, **FAST) as robot:
        assert isinstance(robot, Robot)
        assert robot.ticks_per_rev == 600
        assert robot.speed_unit == pytest.approx(100 * 2 * 3.141592653589793 / 600)
        assert robot.version() == "K-Team Khepera II, BIOS 5.01, protocol 5.00"


def test_encoder_time_is_the_midpoint_on_the_injected_clock(peer_factory) -> None:
    peer = peer_factory(robot_like({"H": lambda line: [(0.03, b"h,1,2\r\n")]}))
    clock = MonotonicClock()
    with KheperaII(peer.path, clock=clock, **FAST) as robot:
        before = clock.now()
        reading = robot.read_encoders()
        after = clock.now()
    assert isinstance(reading, EncoderReading)
    assert before <= reading.t - reading.rtt / 2 and reading.t + reading.rtt / 2 <= after
    assert 0.03 <= reading.rtt < 0.15
    assert reading.t == pytest.approx(before + reading.rtt / 2, abs=0.003)


# ----------------------------------------------------------------------------- recovery


def test_banner_on_open_is_flushed(peer_factory) -> None:
    first = [True]

    def b(line: str) -> object:
        if first[0]:
            first[0] = False
            # The robot was switched on as the port opened: banner, no answer.
            return [(0.0, b"ROM of minirobot KHEPERA II\r\n"), (0.005, b"version 5.01\r\n")]
        return "default"

    peer = peer_factory(robot_like({"B": b}))
    with KheperaII(peer.path, **FAST) as robot:
        assert robot.firmware is not None
        assert robot.stats.resets == 1
        assert robot.read_encoders()[1:3] == (7, -5)


@pytest.mark.parametrize(
    ("first_reply", "counter"),
    [(b"d\r\n", "out_of_step"), (b"h,1\xb7,2\r\n", "garbled")],  # a stray d; a garbled h
)
def test_a_bad_reply_is_recovered_counted_and_reported(
    peer_factory, first_reply: bytes, counter: str
) -> None:
    # Which line is accepted when is the state machine's (tests/test_protocol_khepera_link.py);
    # here: the driver carries its decisions out on a real port, and counts and reports them.
    bad = [True]

    def h(line: str) -> object:
        if bad[0]:
            bad[0] = False
            return first_reply
        return "default"

    peer = peer_factory(robot_like({"H": h}))
    events: list[tuple[str, str]] = []
    with KheperaII(peer.path, on_link_event=lambda k, d: events.append((k, d)), **FAST) as robot:
        reading = robot.read_encoders()
    assert (reading.left, reading.right) == (7, -5)
    assert getattr(robot.stats, counter) == 1
    assert (robot.stats.retries, robot.stats.resyncs, robot.stats.failures) == (1, 1, 0)
    assert [k for k, _ in events] == [counter, "resync"]
    # After the bad line and a quiet line: a barrier B, then the resend.
    assert peer.lines[1:] == ["H", "B", "H", "D,0,0"]


def test_a_noise_line_before_every_reply_still_connects_and_reads_right(peer_factory) -> None:
    answer = robot_like()

    def noisy(line: str) -> bytes:
        reply = answer(line)
        assert isinstance(reply, bytes)
        return b"\xf3\x9a~\x81\r\n" + reply  # line noise just before every answer

    peer = peer_factory(noisy)
    with KheperaII(peer.path, **FAST) as robot:
        assert robot.firmware is not None and robot.firmware.bios == "5.01"
        readings = [robot.read_encoders() for _ in range(3)]
        robot.set_speed(3, 3)
    assert [(r.left, r.right) for r in readings] == [(7, -5), (14, -10), (21, -15)]
    assert robot.stats.garbled == 6 and robot.stats.retries == 0 and robot.stats.failures == 0
    assert peer.lines == ["B", "H", "H", "H", "D,3,3", "D,0,0"]  # every command answered once


def test_a_link_event_handler_that_raises_leaves_the_driver_usable(peer_factory) -> None:
    answer = robot_like()
    held: list[bytes] = []

    def late(line: str) -> bytes:
        if line == "H" and len(peer.lines) == 2:
            held.append(b"h,5,5\r\n")
            return b"\xff\r\n"  # noise; the answer to this H comes late, just before the next
        out = answer(line)
        assert isinstance(out, bytes)
        stale = held.pop() if held else b""
        return stale + out

    seen: list[str] = []

    def handler(kind: str, detail: str) -> None:
        seen.append(kind)
        if len(seen) == 1:
            raise KeyboardInterrupt  # Ctrl-C lands in the middle of an exchange

    peer = peer_factory(late)
    robot = KheperaII(peer.path, on_link_event=handler, **FAST)
    with pytest.raises(KeyboardInterrupt):
        robot.read_encoders()
    # The abandoned H may still be answered, so the next H waits behind a barrier.
    assert robot.read_encoders()[1:3] == (7, -5)  # not the stale h,5,5
    robot.close()
    assert seen == ["garbled", "resync"]
    assert peer.lines == ["B", "H", "B", "H", "D,0,0"]


def test_reset_mid_run_is_reported_and_counts_restart(peer_factory) -> None:
    reset = [False]

    def h(line: str) -> object:
        if reset[0]:
            reset[0] = False
            return b"ROM of minirobot KHEPERA II version 5.01\r\n"
        return "default"

    peer = peer_factory(robot_like({"H": h}))
    with KheperaII(peer.path, **FAST) as robot:
        robot.set_counters(2**31 - 3, 0)
        assert robot.read_encoders().left == 2**31 + 4  # unwrapped past the roll-over
        reset[0] = True
        with pytest.raises(RobotReset, match=r"restarted.*counters were zeroed.*battery"):
            robot.read_encoders()
        # The next reading starts a new continuous count from the robot's raw value.
        raw_next = robot.read_encoders()
        assert raw_next.left == -(2**31) + 4 + 7
    assert robot.stats.resets == 1


# ----------------------------------------------------------------------------- giving up


def test_silent_robot_raises_timeout_naming_what_to_check(peer_factory) -> None:
    peer = peer_factory(lambda line: None)
    with pytest.raises(RobotTimeout) as exc:
        KheperaII(peer.path, **FAST)
    message = str(exc.value)
    assert peer.path in message and "38400 baud" in message
    assert "switched on" in message and "cable" in message and "mode switch" in message
    # Each retry starts with a barrier whose reply letter is not outstanding (E, since the
    # command is B, then H, since an e may still come); the command is resent only once a
    # barrier is answered, so a late reply can never be mistaken for a new one.
    assert peer.lines == ["B", "E", "H"]
    serial.Serial(peer.path, exclusive=True).close()  # the failed open released the port


def test_command_refused_every_time_raises_rejected(peer_factory) -> None:
    peer = peer_factory(robot_like({"K": lambda line: b"Command not found\r\n"}))
    with KheperaII(peer.path, **FAST) as robot, pytest.raises(RobotRejected, match="refused 'K'"):
        robot.motion_status()
    with KheperaII(peer.path, **FAST) as robot:
        pass  # the link is still usable


def test_z_error_every_time_raises_rejected(peer_factory) -> None:
    peer = peer_factory(robot_like({"J": lambda line: b"z,Protocol error\r\n"}))
    with KheperaII(peer.path, **FAST) as robot:
        with pytest.raises(RobotRejected, match="Protocol error"):
            robot.set_profile(20, 64)
        assert robot.stats.rejected == 3


def test_noise_every_time_raises_garbled_naming_the_baud_rate(peer_factory) -> None:
    peer = peer_factory(lambda line: b"\xf3\x9a\xff\x81\r\n")
    with pytest.raises(RobotGarbled, match="baud rate 19200 matches the robot's mode switch"):
        KheperaII(peer.path, baud=19200, **FAST)


def test_unplugged_port_raises_disconnected(tmp_path) -> None:
    peer = ScriptedPeer(robot_like(), link=tmp_path / "ttyKhepera")
    robot = KheperaII(peer.path, **FAST)
    peer.hang_up()
    with pytest.raises(RobotDisconnected, match="USB cable or adapter"):
        robot.read_encoders()
    with pytest.raises(RobotDisconnected, match="lost earlier"):
        robot.read_encoders()
    robot.close()  # the port is gone: nothing can be sent, close() only releases
    assert not robot.is_open


def test_missing_port_and_busy_port_errors(peer_factory, tmp_path) -> None:
    with pytest.raises(RobotPortError, match="labtool ports"):
        KheperaII(str(tmp_path / "ttyUSB7"), **FAST)
    with pytest.raises(RobotPortError, match="socket://"):
        KheperaII("nosuch://robot", **FAST)
    peer = peer_factory()
    with KheperaII(peer.path, **FAST), pytest.raises(RobotPortError, match="another program"):
        KheperaII(peer.path, **FAST)


# ----------------------------------------------------------------------------- leaving the robot stopped


def test_exception_in_with_block_still_stops_the_robot(peer_factory) -> None:
    peer = peer_factory()
    with pytest.raises(ZeroDivisionError), KheperaII(peer.path, **FAST) as robot:
        robot.set_speed(20, 20)
        _ = 1 / 0
    assert peer.lines[-1] == "D,0,0"
    assert not robot.is_open


def test_stop_is_retried_on_close(peer_factory) -> None:
    dropped = itertools.count()

    def d(line: str) -> object:
        if line == "D,0,0" and next(dropped) < 2:
            return None  # the first two stop replies are lost
        return "default"

    peer = peer_factory(robot_like({"D": d}))
    with KheperaII(peer.path, **{**FAST, "retries": 3}):
        pass
    assert [line for line in peer.lines if line.startswith("D")] == ["D,0,0"] * 3


def test_failed_stop_is_reported_without_hiding_the_original_error(peer_factory) -> None:
    peer = peer_factory(robot_like({"D": lambda line: None}))
    with pytest.raises(KeyError) as exc, KheperaII(peer.path, **FAST):
        raise KeyError("engine failed")
    assert any("could not stop the robot" in note for note in exc.value.__notes__)
    robot = KheperaII(peer.path, **FAST)
    with pytest.raises(RobotTimeout, match=r"could not stop.*still be moving"):
        robot.close()
    assert not robot.is_open


# ----------------------------------------------------------------------------- unwrapping


def _wrap(v: int) -> int:
    return (v + 2**31) % 2**32 - 2**31


def test_unwrapper_crosses_the_roll_over_both_ways() -> None:
    u = Int32Unwrapper()
    assert u.update(2**31 - 10) == 2**31 - 10
    assert u.update(-(2**31) + 5) == 2**31 + 5  # forward across +2**31
    assert u.update(2**31 - 1) == 2**31 - 1  # and back
    v = Int32Unwrapper()
    v.rebase(-(2**31) + 2, 0)
    assert v.update(2**31 - 3) == -5  # backward across -2**31
    assert v.to_raw(-5) == 2**31 - 3


@given(st.integers(-(2**40), 2**40), st.lists(st.integers(-(2**31) + 1, 2**31 - 1), max_size=50))
def test_unwrapper_recovers_any_walk(start: int, steps: list[int]) -> None:
    u = Int32Unwrapper()
    u.rebase(_wrap(start), start)
    value = start
    for step in steps:
        value += step
        assert u.update(_wrap(value)) == value
