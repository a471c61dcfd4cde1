"""The real KheperaII driver against the simulated Khepera II: pseudo-terminal, TCP and sim://.

Readings are checked against the simulator's own records -- the reply it put on
the wire for the last H it processed, and its ground truth -- so a reply taken
for another, a lost roll-over or a wrong unit shows up as a wrong number.
"""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from drivers.clock import SimulatedClock
from drivers.khepera import KheperaII
from drivers.robot import RobotGarbled, RobotReset, RobotTimeout
from drivers.sim.khepera import Fault, LinkModel, SimulatedKhepera
from drivers.sim.khepera_servers import BUSY_LINE, PtyServer, TcpServer
from drivers.sim.protocol_sim import attach, detach
from drivers.sim.world import World, WorldParams
from labtool import cli
from protocols.khepera import Counters, ReadCounters, parse_reply

pytestmark = pytest.mark.timeout(60)

FAST = {"reply_timeout": 0.05, "quiet": 0.01, "retries": 3, "reconnect_timeout": 1.0}
ROOT = Path(__file__).resolve().parents[1]


def _wrap(v: int) -> int:
    return (v + 2**31) % 2**32 - 2**31


def last_h_reply(robot: SimulatedKhepera) -> tuple[int, int]:
    """The counters in the last H reply the simulated robot actually sent."""
    for record in reversed(robot.log):
        if record.line == "H" and record.reply is not None:
            reply = parse_reply(record.reply.decode("ascii").rstrip("\r\n"), ReadCounters())
            assert isinstance(reply, Counters)
            return reply.left, reply.right
    raise AssertionError("no H was answered")


@pytest.fixture
def pty_robot(tmp_path):
    robot = SimulatedKhepera(seed=7, stall_duration=0.15, disconnect_duration=0.2, boot_time=0.05)
    server = PtyServer(robot, link_path=tmp_path / "khepera").start()
    yield robot, server
    server.stop()
    assert server.error is None


# ----------------------------------------------------------------------------- pseudo-terminal


def test_pty_version_speeds_and_encoders_match_the_robot(pty_robot) -> None:
    robot, server = pty_robot
    with KheperaII(server.path, **FAST) as k:
        assert k.version() == "K-Team Khepera II, BIOS 5.01, protocol 5.00"
        k.set_speed(20, -10)
        time.sleep(0.4)  # past the acceleration
        assert k.read_speed() == pytest.approx((20, -10), abs=2)
        a = k.read_encoders()
        assert (a.left, a.right) == last_h_reply(robot)
        time.sleep(0.5)
        b = k.read_encoders()
        assert (b.left, b.right) == last_h_reply(robot)
    # 1 unit = 1 pulse / 10 ms: 20 units is 2000 pulses/s (the jitter of the link timing aside).
    dt = b.t - a.t
    assert (b.left - a.left) / dt == pytest.approx(2000, rel=0.03)
    assert (b.right - a.right) / dt == pytest.approx(-1000, rel=0.03)
    assert 0 < a.rtt < 0.05
    # The driver stopped the robot on leaving the block.
    assert robot.received()[-1] == "D,0,0"
    time.sleep(0.6)  # 21 rad/s down to 0 at the 60 rad/s^2 acceleration limit
    assert robot.truth().wheel_speeds == pytest.approx((0.0, 0.0), abs=1e-3)


def test_pty_counter_reset(pty_robot) -> None:
    robot, server = pty_robot
    with KheperaII(server.path, **FAST) as k:
        k.set_speed(30, 30)
        time.sleep(0.2)
        assert k.read_encoders().left > 100
        k.stop()
        time.sleep(0.4)
        k.reset_counters()
        assert robot.truth().counts == (0, 0)
        reading = k.read_encoders()
        assert (reading.left, reading.right) == (0, 0)


@pytest.mark.parametrize("direction", [1, -1])
def test_pty_counters_unwrap_across_32_bit_roll_over(pty_robot, direction: int) -> None:
    robot, server = pty_robot
    start = (2**31 - 300) * direction
    with KheperaII(server.path, **FAST) as k:
        k.set_counters(start, -start)
        k.set_speed(40 * direction, -40 * direction)  # 4000 pulses/s: across in about 0.1 s
        readings = []
        for _ in range(8):
            time.sleep(0.05)
            readings.append(k.read_encoders())
        k.stop()
    lefts = [r.left for r in readings]
    rights = [r.right for r in readings]
    assert lefts == sorted(lefts, reverse=direction < 0) and rights == sorted(rights, reverse=direction > 0)
    assert abs(lefts[-1]) > 2**31 and abs(rights[-1]) > 2**31  # past the roll-over, no jump back
    assert abs(lefts[-1] - start) < 4000 and abs(rights[-1] + start) < 4000
    # ... and each is the robot's wrapped counter, unwrapped.
    assert (_wrap(lefts[-1]), _wrap(rights[-1])) == last_h_reply(robot)


@pytest.mark.parametrize("fault", [Fault.DROP, Fault.GARBLE, Fault.GARBLE_COMMAND, Fault.STALL])
def test_pty_recovers_from_each_fault_without_mixing_replies(pty_robot, fault: Fault) -> None:
    robot, server = pty_robot
    with KheperaII(server.path, **FAST) as k:
        k.set_speed(25, -25)  # moving: every H reply differs from the one before
        time.sleep(0.1)
        k.read_encoders()
        robot.inject(fault)
        reading = k.read_encoders()
        # The accepted reply is the last H the robot answered, not an earlier, late one.
        assert (reading.left, reading.right) == last_h_reply(robot)
        follow = k.read_encoders()
        assert (follow.left, follow.right) == last_h_reply(robot)
        assert follow.left > reading.left
    assert [f.kind for f in robot.faults] == [fault]
    assert k.stats.retries >= 1 and k.stats.failures == 0
    if fault is Fault.STALL:
        # The stalled robot answered the first H late; it was discarded by the barrier.
        answered = [r for r in robot.log if r.line == "H" and r.reply is not None]
        assert len(answered) >= 4


def test_pty_disconnect_is_recovered_through_a_stable_device_name(pty_robot) -> None:
    robot, server = pty_robot
    with KheperaII(server.path, **FAST) as k:
        k.set_speed(10, 10)
        generation = robot.generation
        robot.inject(Fault.DISCONNECT)
        reading = k.read_encoders()
        assert (reading.left, reading.right) == last_h_reply(robot)
        # A new pseudo-terminal (the kernel may reuse its number) behind the same name.
        assert robot.generation > generation
        assert os.path.realpath(server.path) == server.tty_path
    assert k.stats.reconnects == 1


def test_pty_reset_mid_run_is_reported(pty_robot) -> None:
    robot, server = pty_robot
    with KheperaII(server.path, **FAST) as k:
        k.set_speed(20, 20)
        time.sleep(0.1)
        robot.inject(Fault.RESET)
        with pytest.raises(RobotReset):
            k.read_encoders()
        # The robot is up again, stopped, with its counters restarted near zero.
        reading = k.read_encoders()
        assert abs(reading.left) < 300
    assert robot.faults[0].kind is Fault.RESET


def test_pty_banner_at_power_on_is_flushed_by_open(pty_robot) -> None:
    robot, server = pty_robot
    robot.power_on()  # the robot is booting as the port opens: banner in 50 ms
    with KheperaII(server.path, **FAST) as k:
        assert k.firmware is not None
        assert k.read_encoders() is not None


def test_pty_wrong_baud_rate_is_reported_as_such(pty_robot) -> None:
    _, server = pty_robot
    with pytest.raises(RobotGarbled, match="baud rate 9600 matches the robot's mode switch"):
        KheperaII(server.path, baud=9600, **FAST)


# ----------------------------------------------------------------------------- TCP


def test_tcp_transport_and_reconnect() -> None:
    robot = SimulatedKhepera(seed=3, disconnect_duration=0.2)
    with TcpServer(robot) as server, KheperaII(server.url, **FAST) as k:
        assert server.url.startswith("socket://127.0.0.1:")
        k.set_speed(15, 15)
        time.sleep(0.1)
        before = k.read_encoders()
        assert (before.left, before.right) == last_h_reply(robot)
        robot.inject(Fault.DISCONNECT)
        reading = k.read_encoders()
        assert (reading.left, reading.right) == last_h_reply(robot)
        assert k.stats.reconnects == 1


def _read_until_closed(sock: socket.socket, limit: float = 3.0) -> bytes:
    """Everything the server sends until it closes its end (a reset would raise here)."""
    sock.settimeout(limit)
    data = b""
    while chunk := sock.recv(4096):
        data += chunk
    return data


def test_tcp_second_client_is_told_the_robot_is_busy_and_the_first_keeps_it() -> None:
    robot = SimulatedKhepera(seed=3)
    with TcpServer(robot) as server, KheperaII(server.url, **FAST) as k:
        with socket.create_connection((server.host, server.port), timeout=3.0) as second:
            second.sendall(b"D,50,50\n")  # a client that talks at once is not reset either
            assert _read_until_closed(second) == BUSY_LINE
        # A second driver is told why it got no answer.
        with pytest.raises(RobotTimeout, match="last line received was 'busy: another client"):
            KheperaII(server.url, **FAST)
        assert "Khepera II" in k.version()  # the first client never noticed
        k.set_speed(3, 3)
    assert "D,50,50" not in robot.received()  # the refused client's command never reached the robot
    assert robot.received()[-2:] == ["D,3,3", "D,0,0"]


def test_tcp_replies_queued_for_a_client_that_left_never_reach_the_next() -> None:
    robot = SimulatedKhepera(seed=3, link=LinkModel(latency=0.0, jitter=0.0))
    with TcpServer(robot) as server:
        robot.inject(Fault.STALL, duration=0.3)  # the robot is busy when the first client leaves
        with socket.create_connection((server.host, server.port), timeout=3.0) as first:
            first.sendall(b"D,10,10\nH\n")
            for _ in range(300):  # until the robot has both lines (bounded: 3 s)
                if len(robot.received()) == 2:
                    break
                time.sleep(0.01)
        with socket.create_connection((server.host, server.port), timeout=3.0) as second:
            second.sendall(b"B\n")
            second.settimeout(3.0)
            data = b""
            while b"\n" not in data and (chunk := second.recv(4096)):
                data += chunk
    # The first client's answers (d, then h,...) would come first: the robot answers in order.
    assert data == b"b,5.01,5.00\r\n"
    d, h, b = robot.log
    assert (d.line, h.line, b.line) == ("D,10,10", "H", "B")
    # Its commands took effect (the stop a leaving client sent must still stop the robot) ...
    assert d.t_processed is not None and h.t_processed is not None
    # ... and their replies went nowhere.
    assert d.reply is None and h.reply is None and b.reply == b"b,5.01,5.00\r\n"


def test_tcp_server_refuses_a_port_out_of_range() -> None:
    with pytest.raises(ValueError, match="0 to 65535"):
        TcpServer(SimulatedKhepera(seed=1), port=99999)


# ----------------------------------------------------------------------------- in-process, fast


def test_sim_url_runs_100_s_on_a_simulated_clock_with_faults_all_recovered() -> None:
    """The functional half; the wall time per simulated second is bench/robot_link.py's sim:// run,
    where a loaded machine slows a figure instead of failing the suite."""
    clock = SimulatedClock()
    world = World(WorldParams(), seed=11)
    robot = SimulatedKhepera(world, clock=clock, seed=11, fault_rate=0.05)
    url = attach(robot)
    try:
        with KheperaII(url, clock=clock) as k:
            k.reset_counters()
            mixups = 0
            n = 0
            next_t = clock.now()
            while clock.now() < 100.0:
                phase = int(clock.now() // 10)
                k.set_speed(*((15, 5) if phase % 2 else (-8, 12)))
                for _ in range(10):
                    r = k.read_encoders()
                    n += 1
                    mixups += (_wrap(r.left), _wrap(r.right)) != last_h_reply(robot)
                    next_t += 0.06
                    clock.advance_to(next_t)
            k.stop()
            clock.sleep(1.0)
            final = k.read_encoders()
            truth = robot.truth()  # the robot is at rest: the world at "now" is the world at the last H
    finally:
        detach(url)
    assert mixups == 0
    assert len(robot.faults) > 50  # about 5 % of some 1800 commands
    assert k.stats.failures == 0 and k.stats.retries >= len(robot.faults)
    # The unwrapped counts end where the robot's counters are.
    assert (final.left, final.right) == truth.counts
    # ... and agree with the true wheel angles to within a pulse.
    rad = 2 * math.pi / 600
    assert final.left * rad == pytest.approx(truth.wheel_angles[0], abs=1.5 * rad)
    assert n > 1500


def test_sim_url_position_mode_reaches_its_targets() -> None:
    clock = SimulatedClock()
    robot = SimulatedKhepera(clock=clock, seed=1, link=LinkModel(baud=115200))
    url = attach(robot)
    try:
        with KheperaII(url, clock=clock, baud=115200) as k:
            k.reset_counters()
            k.set_profile(40, 64)
            k.set_position_targets(600, -300)
            status = k.motion_status()
            assert not status.left.target_reached
            for _ in range(400):
                clock.sleep(0.05)
                status = k.motion_status()
                if status.left.target_reached and status.right.target_reached:
                    break
            reading = k.read_encoders()
    finally:
        detach(url)
    assert status.left.target_reached and status.right.target_reached
    assert reading.left == pytest.approx(600, abs=1) and reading.right == pytest.approx(-300, abs=1)
    assert clock.now() < 5.0  # a triangular profile at 2500 pulses/s^2 takes about 1 s


def test_sim_robot_answers_exactly_as_the_robot_does() -> None:
    clock = SimulatedClock()
    robot = SimulatedKhepera(clock=clock, seed=2, link=LinkModel(latency=0.0, jitter=0.0))
    robot.connect()

    def ask(line: bytes) -> bytes:
        robot.receive(line, clock.now())
        clock.sleep(0.05)
        return robot.poll(clock.now())

    assert ask(b"B\n") == b"b,5.01,5.00\r\n"
    assert ask(b"D,10,-10\n") == b"d\r\n"
    assert ask(b"G,5,-5\r") == b"g\r\n"  # CR alone ends a command too
    assert ask(b"H\n").startswith(b"h,")
    assert ask(b"X\n") == b"Command not found\r\n"
    assert ask(b"D,500,0\n") == b"z,Protocol error\r\n"
    assert ask(b"L,1,1\n") == b"l\r\n" and robot.truth().leds == (False, True)
    assert ask(b"\n") == b""  # an empty line gets no answer
    robot.inject(Fault.RESET)
    ask(b"H\n")
    clock.sleep(1.0)
    banner = robot.poll(clock.now())
    assert banner.startswith(b"ROM of minirobot KHEPERA") and banner.endswith(b"\r\n")
    assert robot.truth().counts[0] < 100  # zeroed at the reset
    assert robot.received() == ["B", "D,10,-10", "G,5,-5", "H", "X", "D,500,0", "L,1,1", "H"]


def test_sim_link_timing_is_latency_plus_wire_time() -> None:
    clock = SimulatedClock()
    robot = SimulatedKhepera(clock=clock, link=LinkModel(baud=9600, latency=0.004, jitter=0.0))
    robot.connect()
    robot.receive(b"H\n", 0.0)
    reply_len = len(b"h,0,0\r\n")
    expected = (2 + reply_len) * 11 / 9600 + 0.004
    assert robot.next_due() == pytest.approx(2 * 11 / 9600 + 0.004)
    assert robot.poll(expected - 1e-6) == b""
    assert robot.poll(expected + 1e-9) == b"h,0,0\r\n"


# ----------------------------------------------------------------------------- commands


def _spawn(*args: str) -> subprocess.Popen[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen(
        [sys.executable, "-m", "labtool", "mock-robot", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
        env=env,
    )


@pytest.mark.parametrize("where", [["--pty"], ["--tcp", "0"]])
def test_mock_robot_command_prints_where_to_connect_and_stops_on_sigterm(where: list[str]) -> None:
    proc = _spawn(*where, "--seed", "5", "--true", "0.0079,0.0081,0.054")
    try:
        assert proc.stdout is not None
        target = proc.stdout.readline().strip()
        assert target.startswith("/dev/") if where[0] == "--pty" else target.startswith("socket://127.0.0.1:")
        with KheperaII(target, **FAST) as k:
            assert "Khepera II" in k.version()
            k.set_speed(5, 5)
            if where[0] == "--tcp":
                host, port = target.removeprefix("socket://").split(":")
                with socket.create_connection((host, int(port)), timeout=3.0) as second:
                    assert _read_until_closed(second) == BUSY_LINE
    finally:
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err
    assert "stopped" in err


def test_mock_robot_rejects_bad_options(capsys) -> None:
    assert cli.main(["mock-robot", "--baud", "1234"]) == 2
    assert "9600" in capsys.readouterr().err
    assert cli.main(["mock-robot", "--fault-rate", "2"]) == 2


@pytest.mark.parametrize("port", ["99999", "65536", "-1", "abc", "8O80", "", "٣"])
def test_mock_robot_refuses_a_bad_tcp_port_in_one_sentence(capsys, port: str) -> None:
    assert cli.main(["mock-robot", "--tcp", port]) == 2
    err = capsys.readouterr().err
    assert err == f"labtool: --tcp {port}: give a port number from 0 to 65535 (0: any free port)\n"


def test_mock_robot_refuses_a_port_in_use_in_one_sentence(capsys) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen(1)
        port = taken.getsockname()[1]
        assert cli.main(["mock-robot", "--tcp", str(port)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"labtool: --tcp {port}: port {port} on 127.0.0.1 is in use")
    assert "choose another port" in err and len(err.splitlines()) == 1


def test_ports_check_reports_the_robot_and_maps_failures_to_exit_3(capsys) -> None:
    robot = SimulatedKhepera(seed=4)  # real time: the command uses the monotonic clock
    url = attach(robot)
    try:
        assert cli.main(["ports", "--check", url]) == 0
        out = capsys.readouterr().out
        assert out.startswith(url) and "BIOS 5.01" in out
        robot.inject(Fault.DROP, count=100)  # the robot stops answering
        assert cli.main(["ports", "--check", url]) == 3
        err = capsys.readouterr().err
        assert err.startswith("labtool: ") and "did not answer" in err and len(err.splitlines()) == 1
    finally:
        detach(url)
    assert cli.main(["ports", "--check", "/dev/nonexistent-robot"]) == 3
    assert "labtool ports" in capsys.readouterr().err


def test_ports_lists_serial_ports(monkeypatch, capsys) -> None:
    from serial.tools import list_ports, list_ports_common

    info = list_ports_common.ListPortInfo("/dev/ttyUSB0", skip_link_detection=True)
    info.description, info.hwid = "FT232R USB UART", "USB VID:PID=0403:6001"
    monkeypatch.setattr(list_ports, "comports", lambda include_links=False: [info])
    assert cli.main(["ports"]) == 0
    assert capsys.readouterr().out == "/dev/ttyUSB0\tFT232R USB UART\tUSB VID:PID=0403:6001\n"
    monkeypatch.setattr(list_ports, "comports", lambda include_links=False: [])
    assert cli.main(["ports"]) == 0
    assert "no serial ports found" in capsys.readouterr().err


def test_commands_from_two_threads_never_interleave(pty_robot) -> None:
    robot, server = pty_robot
    errors: list[BaseException] = []
    with KheperaII(server.path, **FAST) as k:

        def poll() -> None:
            try:
                for _ in range(40):
                    k.read_encoders()
            except BaseException as exc:  # reported below
                errors.append(exc)

        thread = threading.Thread(target=poll)
        thread.start()
        for i in range(40):
            k.set_speed(i % 10, -(i % 10))
        thread.join()
    assert errors == []
    # Interleaved commands would show as garbled, out-of-step or stray replies; a timeout on a busy
    # machine (retried) is not interleaving.
    s = k.stats
    assert (s.garbled, s.out_of_step, s.stray, s.rejected) == (0, 0, 0, 0)
    assert s.exchanges == 1 + 40 + 40 + 1
    assert 40 <= robot.received().count("H") <= 40 + s.retries
