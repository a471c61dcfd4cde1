"""The robot link's transcript (drivers/wire_log.py): written as the bytes cross, replayed to the driver.

Every transcript in tests/fixtures/wire/ -- made by tests/fixtures/make_wire_transcripts.py, and
any a real robot's first session leaves there -- is replayed against the real `KheperaII`
through a fake serial port (tests/wire_replay): the driver must write exactly the recorded
bytes (barriers and resends included) and read back the values the robot sent.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from wire_replay import ReplayMismatch, replay, robot_lines, serve

from drivers.clock import SimulatedClock
from drivers.khepera import KheperaII
from drivers.robot import EncoderReading
from drivers.wire_log import (
    PORT,
    RECEIVED,
    SENT,
    TranscriptError,
    WireTranscript,
    load_transcript,
    parse_transcript,
)
from labtool.cli import main
from protocols.khepera import Counters, ProtocolError, ReadCounters, parse_reply

FIXTURES = Path(__file__).resolve().parent / "fixtures" / "wire"
TRANSCRIPTS = sorted(FIXTURES.glob("*.wire"))


def _replayed(chunks):
    """The driver opened as the recording's first line says (its baud sets the reply deadlines)."""
    words = chunks[0].text.split()
    assert words[0] == "open", chunks[0]
    clock = SimulatedClock()
    url, state = serve(chunks, clock)
    robot = KheperaII(url, clock=clock, baud=int(words[2]), rtscts="rtscts" in words)
    return robot, state, replay(robot, state)


@pytest.mark.parametrize("path", TRANSCRIPTS, ids=[p.stem for p in TRANSCRIPTS])
def test_every_fixture_transcript_replays_byte_for_byte_against_the_driver(path: Path) -> None:
    chunks = load_transcript(path)
    robot, state, calls = _replayed(chunks)
    assert state.pos == len(chunks), f"the replay stopped at {state.where()}"
    # The driver wrote exactly what the recorded host wrote, resends and barriers included.
    assert b"".join(state.writes) == b"".join(c.data for c in chunks if c.direction == SENT)
    # Each encoder reading is one of the robot's 'h' lines, in their order (a line the driver
    # drained or took for a late reply to a failed try is skipped, not read).
    counters = iter(
        (c.left, c.right)
        for c in (_counters(line) for line in robot_lines(chunks))
        if c is not None
    )
    readings = [(r.left, r.right) for _, r in calls if isinstance(r, EncoderReading)]
    asked = sum(1 for command, _ in calls if command == ReadCounters())
    assert readings and len(readings) == asked
    assert all(reading in counters for reading in readings)
    assert not robot.is_open


def _counters(line: str) -> Counters | None:
    try:
        reply = parse_reply(line, ReadCounters())
    except ProtocolError:
        return None
    return reply if isinstance(reply, Counters) else None


def test_the_padded_firmware_fixture_exercises_padding_and_every_recovery() -> None:
    chunks = load_transcript(FIXTURES / "padded-firmware.wire")
    lines = robot_lines(chunks)
    assert any(line.startswith("h,") and "+" in line and "  " in line for line in lines)
    robot, _, calls = _replayed(chunks)
    stats = robot.stats
    assert stats.retries >= 2 and stats.resyncs >= 1 and stats.timeouts >= 1 and stats.garbled >= 1
    assert stats.failures == 0
    first = next(r for _, r in calls if isinstance(r, EncoderReading))
    assert (first.left, first.right) == (13, -14)  # "h,   +13,   -14"


def test_a_driver_that_writes_other_bytes_is_caught_at_the_first_difference() -> None:
    chunks = load_transcript(FIXTURES / "khepera-faults.wire")
    clock = SimulatedClock()
    url, _ = serve(chunks, clock)
    robot = KheperaII(url, clock=clock, baud=9600, rtscts=True)
    robot.version()  # the recording reset the counters (G,0,0) here
    with pytest.raises(ReplayMismatch, match=r"wrote b'H\\n' where the recording has b'G,0,0\\n'"):
        robot.read_encoders()


def test_the_transcript_keeps_every_byte_with_its_time_and_the_port_events(tmp_path: Path) -> None:
    path = tmp_path / "t.wire"
    clock = SimulatedClock(5.0)
    wire = WireTranscript(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL), clock=clock)
    wire.port("open /dev/ttyUSB0 9600 8N2 rtscts")
    wire(">", b"H\n")
    clock.sleep(0.0334)
    wire("<", b"h,  +12,\xff-4\r\n")
    wire.close()
    wire("<", b"late")  # after close: counted, never raised into the driver
    text = path.read_text()
    assert text.splitlines() == [
        "# labtool wire transcript 1",
        "0.000000 ! open /dev/ttyUSB0 9600 8N2 rtscts",
        "0.000000 > b'H\\n'",
        "0.033400 < b'h,  +12,\\xff-4\\r\\n'",
    ]
    chunks = parse_transcript(text.splitlines())
    assert [(c.direction, c.data) for c in chunks[1:]] == [(SENT, b"H\n"), (RECEIVED, b"h,  +12,\xff-4\r\n")]
    assert chunks[0].direction == PORT and wire.lost == 1


@pytest.mark.parametrize(
    ("line", "said"),
    [
        ("0.1 > 'H\\n'", "not a bytes literal"),
        ("0.1 ? b'H'", "expected 'TIME DIRECTION DATA'"),
        ("x > b'H'", "not a time"),
        ("0.1 > __import__('os')", "not a bytes literal"),
    ],
)
def test_a_damaged_transcript_line_is_named(line: str, said: str) -> None:
    with pytest.raises(TranscriptError, match=f"t.wire, line 2: .*{said}|line 2: {said}"):
        parse_transcript(["# labtool wire transcript 1", line], name="t.wire")


def test_a_run_with_log_wire_leaves_a_transcript_that_replays(tmp_path: Path) -> None:
    from labtool.capture.rig import RigSpec
    from labtool.capture.run import LabRun, RunRequest
    from labtool.kinematics.profiles import load_profile
    from labtool.planning.choice import phase_plans

    profile = load_profile("khepera2")
    plans = [phase_plans(profile, path="circle", duration=1.0, validation=0.0, shape={"radius": 0.1})[0]]
    wire = tmp_path / "first.wire"
    rig = RigSpec(seed=4, image_size=(640, 480), rtscts=True, log_wire=wire)
    request = RunRequest(plans=plans, profile=profile, rig=rig, component="test", out=tmp_path / "s")
    with LabRun(request) as lab:
        assert lab.run().status == "complete"
    chunks = load_transcript(wire)
    assert chunks[0].text.endswith("38400 8N2 rtscts") and chunks[-1].text == "close"
    assert [c.data for c in chunks[-4:-1]] == [b"D,0,0\n", b"d", b"\r\n"]  # the final stop
    _, state, calls = _replayed(chunks)
    assert state.pos == len(chunks) and sum(1 for c, _ in calls if c == ReadCounters()) > 15


def test_log_wire_refuses_an_existing_file_before_the_robot_moves(tmp_path, capsys) -> None:
    wire = tmp_path / "first.wire"
    wire.write_text("an earlier robot's transcript\n")
    rc = main(["run", "--robot", "mock", "--fast", "--path", "circle", "--duration", "2", "--validation",
               "0", "--log-wire", str(wire), "--out", str(tmp_path / "s")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.startswith("labtool: --log-wire") and "exists" in err
    assert len(err.splitlines()) == 1
    assert wire.read_text() == "an earlier robot's transcript\n" and not (tmp_path / "s").exists()
