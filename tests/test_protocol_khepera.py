"""protocols.khepera: exact bytes, exact parsing, the robot's own error lines, and the framer's bounds."""

from __future__ import annotations

import contextlib

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocols import khepera as kp
from protocols.khepera import (
    Ack,
    Ambient,
    BannerSeen,
    CommandNotFound,
    Counters,
    GarbledLine,
    InvalidArgument,
    LineFramer,
    LineTooLong,
    MalformedReply,
    MotionStatus,
    Proximity,
    ReadAmbient,
    ReadCounters,
    ReadMotionStatus,
    ReadProximity,
    ReadSpeed,
    ReadVersion,
    RobotError,
    SetCounters,
    SetLed,
    SetPositionPid,
    SetPositionTargets,
    SetProfile,
    SetSpeed,
    SetSpeedPid,
    UnexpectedReply,
    UnknownCommand,
    Version,
    WheelMotion,
    WheelSpeeds,
    encode_command,
    encode_reply,
    parse_command,
    parse_reply,
)

# ----------------------------------------------------------------------------- commands on the wire


@pytest.mark.parametrize(
    ("command", "wire"),
    [
        (ReadVersion(), b"B\n"),
        (SetSpeed(10, -10), b"D,10,-10\n"),
        (SetSpeed(-127, 127), b"D,-127,127\n"),
        (ReadSpeed(), b"E\n"),
        (SetCounters(0, 0), b"G,0,0\n"),
        (SetCounters(-(2**31), 2**31 - 1), b"G,-2147483648,2147483647\n"),
        (ReadCounters(), b"H\n"),
        (SetPositionTargets(1200, -600), b"C,1200,-600\n"),
        (SetProfile(20, 64, 20, 64), b"J,20,64,20,64\n"),
        (ReadMotionStatus(), b"K\n"),
        (SetLed(1, 2), b"L,1,2\n"),
        (ReadProximity(), b"N\n"),
        (ReadAmbient(), b"O\n"),
        (SetSpeedPid(3800, 800, 100), b"A,3800,800,100\n"),
        (SetPositionPid(3000, 20, 4000), b"F,3000,20,4000\n"),
    ],
)
def test_command_bytes_are_exact(command: kp.Command, wire: bytes) -> None:
    assert encode_command(command) == wire
    # ... and the robot side reads back the same command.
    assert parse_command(wire.decode().rstrip("\n")) == command


@pytest.mark.parametrize(
    "build",
    [
        lambda: SetSpeed(128, 0),
        lambda: SetSpeed(0, -128),
        lambda: SetSpeed(1.5, 0),  # rounding is the driver's job, explicitly
        lambda: SetSpeed(True, 0),
        lambda: SetCounters(2**31, 0),
        lambda: SetPositionTargets(0, -(2**31) - 1),
        lambda: SetProfile(0, 64, 20, 64),
        lambda: SetProfile(20, 256, 20, 64),
        lambda: SetLed(2, 1),
        lambda: SetLed(0, 3),
        lambda: SetSpeedPid(-1, 0, 0),
        lambda: SetPositionPid(0, 0, 70000),
    ],
)
def test_encoders_reject_arguments_the_robot_would_refuse(build) -> None:
    with pytest.raises(InvalidArgument):
        build()


def test_invalid_argument_is_a_value_error() -> None:
    with pytest.raises(ValueError, match="left speed must be in"):
        SetSpeed(500, 0)


# ----------------------------------------------------------------------------- replies


@pytest.mark.parametrize(
    ("command", "line", "expected"),
    [
        (ReadVersion(), "b,5.01,5.00", Version("5.01", "5.00")),
        (SetSpeed(1, 2), "d", Ack("D")),
        (ReadSpeed(), "e,-3,4", WheelSpeeds(-3, 4)),
        (SetCounters(0, 0), "g", Ack("G")),
        (ReadCounters(), "h,-2147483648,2147483647", Counters(-(2**31), 2**31 - 1)),
        (SetPositionTargets(5, 5), "c", Ack("C")),
        (SetProfile(20, 64, 20, 64), "j", Ack("J")),
        (
            ReadMotionStatus(),
            "k,1,0,0,0,0,-37",
            MotionStatus(WheelMotion(True, 0, 0), WheelMotion(False, 0, -37)),
        ),
        (SetLed(0, 1), "l", Ack("L")),
        (ReadProximity(), "n,0,1,2,3,1023,5,6,7", Proximity((0, 1, 2, 3, 1023, 5, 6, 7))),
        (
            ReadAmbient(),
            "o,500,499,498,497,496,495,494,493",
            Ambient((500, 499, 498, 497, 496, 495, 494, 493)),
        ),
        (SetSpeedPid(1, 2, 3), "a", Ack("A")),
        (SetPositionPid(1, 2, 3), "f", Ack("F")),
    ],
)
def test_replies_parse_exactly(command: kp.Command, line: str, expected: kp.Reply) -> None:
    assert parse_reply(line, command) == expected
    # The robot side produces exactly the line the host parses.
    assert encode_reply(expected) == line.encode() + b"\r\n"


def test_robot_error_lines_are_typed() -> None:
    with pytest.raises(CommandNotFound) as nf:
        parse_reply("Command not found", ReadCounters())
    assert nf.value.line == "Command not found"
    with pytest.raises(RobotError) as z:
        parse_reply("z,Protocol error", SetSpeed(1, 1))
    assert "Protocol error" in str(z.value)
    with pytest.raises(RobotError):
        parse_reply("z,Wrong argument", SetSpeed(1, 1))  # any z, line is the robot's refusal
    with pytest.raises(BannerSeen):
        parse_reply("ROM of minirobot KHEPERA II version 5.01", ReadCounters())


def test_wrong_echo_letter_means_out_of_step() -> None:
    with pytest.raises(UnexpectedReply) as exc:
        parse_reply("d", ReadCounters())
    assert exc.value.expected == "h"
    with pytest.raises(UnexpectedReply):
        parse_reply("h,1,2", SetSpeed(0, 0))


@pytest.mark.parametrize(
    ("command", "line"),
    [
        (ReadCounters(), "h"),
        (ReadCounters(), "h,1"),
        (ReadCounters(), "h,1,2,3"),
        (ReadCounters(), "h,1, 2"),
        (ReadCounters(), "h,+1,2"),
        (ReadCounters(), "h,1_0,2"),
        (ReadCounters(), "h,00,0"),  # printf("%d") never pads: a digit was garbled on the way
        (ReadCounters(), "h,0,-0"),
        (ReadCounters(), "h,2147483648,0"),  # past the 32-bit counter
        (ReadCounters(), "h,,"),
        (SetSpeed(0, 0), "d,0"),
        (ReadVersion(), "b,5.01"),
        (ReadProximity(), "n,1,2,3"),
        (ReadProximity(), "n,0,0,0,0,0,0,0,1024"),
        (ReadMotionStatus(), "k,2,0,0,1,0,0"),
        (ReadCounters(), "hello"),
        (ReadCounters(), "H,1,2"),
    ],
)
def test_malformed_replies_are_rejected(command: kp.Command, line: str) -> None:
    with pytest.raises(MalformedReply):
        parse_reply(line, command)


@pytest.mark.parametrize(
    ("wire", "command", "reply"),
    [
        (b"h,+120,-4\r\n", ReadCounters(), Counters(120, -4)),  # "%+d"
        (b"h,  +120,    -4\r\n", ReadCounters(), Counters(120, -4)),  # "%+6d"
        (b"h,   120,    -4\r\n", ReadCounters(), Counters(120, -4)),  # "%6d"
        (b"h,120   ,-4    \r\n", ReadCounters(), Counters(120, -4)),  # "%-6d"
        (b"h,000120,-00004\r\n", ReadCounters(), Counters(120, -4)),  # "%06d"
        (b"h, 120,-4\r\n", ReadCounters(), Counters(120, -4)),  # "% d"
        (b"h,+0,+0\r\n", ReadCounters(), Counters(0, 0)),
        (b"e,  +3,  -3\r\n", ReadSpeed(), WheelSpeeds(3, -3)),
        (
            b"n,  +1,  +2,  +3,  +4,  +5,  +6,  +7,+1023\r\n",
            ReadProximity(),
            Proximity((1, 2, 3, 4, 5, 6, 7, 1023)),
        ),
    ],
)
def test_numbers_padded_or_signed_by_one_printf_conversion_are_read(
    wire: bytes, command: kp.Command, reply: kp.Reply
) -> None:
    (line,) = LineFramer().feed(wire)
    assert parse_reply(line, command) == reply


@pytest.mark.parametrize("number_format", ["%d", "%+d", "%+6d", "%06d", "%-5d", "% d"])
def test_a_firmware_of_any_number_format_is_read_back_exactly(number_format: str) -> None:
    for reply, command in (
        (Counters(-2147483648, 2147483647), ReadCounters()),
        (Counters(0, -1), ReadCounters()),
        (MotionStatus(WheelMotion(True, 0, -12), WheelMotion(False, 1, 7)), ReadMotionStatus()),
    ):
        (line,) = LineFramer().feed(encode_reply(reply, number_format))
        assert parse_reply(line, command) == reply


def test_robot_side_tells_unknown_commands_from_bad_arguments() -> None:
    for line in ("X", "", "d,1,2", "list", "Q,1"):
        with pytest.raises(UnknownCommand):
            parse_command(line)
    for line in ("D", "D,1", "D,1,2,3", "D,a,b", "D,500,0", "H,1", "L,5,1", "G,1, 2"):
        with pytest.raises(InvalidArgument):
            parse_command(line)
    # KiKS's two-argument J applies one profile to both wheels.
    assert parse_command("J,30,50") == SetProfile(30, 50, 30, 50)


# ----------------------------------------------------------------------------- framer


def test_framer_handles_crlf_cr_lf_and_split_terminators() -> None:
    f = LineFramer()
    assert f.feed(b"h,1,2\r\nd\r") == ["h,1,2", "d"]
    assert f.feed(b"\nb,5.01,5.00\n") == ["b,5.01,5.00"]  # the LF of a split CRLF is not a line
    assert f.feed(b"h,3") == []
    assert f.pending == 3
    assert f.feed(b",4\r\n") == ["h,3,4"]
    assert f.pending == 0


def test_framer_reports_non_ascii_lines() -> None:
    out = LineFramer().feed(b"h,1\x8d2\r\nd\r\n")
    assert isinstance(out[0], GarbledLine) and out[0].raw == b"h,1\x8d2"
    assert out[1] == "d"
    (tab,) = LineFramer().feed(b"h,1\t2\n")
    assert isinstance(tab, GarbledLine)


def test_framer_discards_over_long_lines_without_growing() -> None:
    f = LineFramer(max_line=16)
    out = f.feed(b"x" * 10)
    assert out == [] and f.pending == 10
    out = f.feed(b"y" * 100)  # past the bound: dropped now, reported at the line end
    assert out == [] and f.pending == 0
    out = f.feed(b"z" * 1000 + b"\r\nd\r\n")
    assert f.pending == 0
    assert isinstance(out[0], LineTooLong) and out[0].discarded == 1110
    assert out[1] == "d"  # the next line is intact


def test_framer_reset_drops_a_partial_line() -> None:
    f = LineFramer()
    f.feed(b"h,12")
    f.reset()
    assert f.feed(b"d\r\n") == ["d"]


# ----------------------------------------------------------------------------- properties

_COMMANDS = [
    ReadVersion(),
    SetSpeed(0, 0),
    ReadSpeed(),
    SetCounters(0, 0),
    ReadCounters(),
    SetPositionTargets(0, 0),
    SetProfile(20, 64, 20, 64),
    ReadMotionStatus(),
    SetLed(0, 0),
    ReadProximity(),
    ReadAmbient(),
    SetSpeedPid(1, 1, 1),
    SetPositionPid(1, 1, 1),
]

_speed = st.integers(-kp.MAX_SPEED_UNITS, kp.MAX_SPEED_UNITS)
_int32 = st.integers(kp.INT32_MIN, kp.INT32_MAX)
_pid = st.integers(0, 65535)
_commands = st.one_of(
    st.just(ReadVersion()),
    st.builds(SetSpeed, _speed, _speed),
    st.just(ReadSpeed()),
    st.builds(SetCounters, _int32, _int32),
    st.just(ReadCounters()),
    st.builds(SetPositionTargets, _int32, _int32),
    st.builds(
        SetProfile,
        st.integers(1, kp.MAX_SPEED_UNITS),
        st.integers(1, 255),
        st.integers(1, kp.MAX_SPEED_UNITS),
        st.integers(1, 255),
    ),
    st.just(ReadMotionStatus()),
    st.builds(SetLed, st.integers(0, 1), st.integers(0, 2)),
    st.just(ReadProximity()),
    st.just(ReadAmbient()),
    st.builds(SetSpeedPid, _pid, _pid, _pid),
    st.builds(SetPositionPid, _pid, _pid, _pid),
)
_sensor = st.tuples(*[st.integers(0, kp.SENSOR_MAX)] * kp.SENSOR_COUNT)
_wheel = st.builds(WheelMotion, st.booleans(), st.integers(0, 1), _int32)
_version_field = st.from_regex(r"[0-9]{1,2}\.[0-9]{2}", fullmatch=True)


def _reply_for(command: kp.Command) -> st.SearchStrategy[kp.Reply]:
    if command.setter:
        return st.just(Ack(command.letter))
    return {
        "B": st.builds(Version, _version_field, _version_field),
        "E": st.builds(WheelSpeeds, _int32, _int32),
        "H": st.builds(Counters, _int32, _int32),
        "K": st.builds(MotionStatus, _wheel, _wheel),
        "N": st.builds(Proximity, _sensor),
        "O": st.builds(Ambient, _sensor),
    }[command.letter]


@given(_commands)
def test_command_encode_parse_round_trip(command: kp.Command) -> None:
    wire = encode_command(command)
    (line,) = LineFramer().feed(wire)
    assert parse_command(line) == command


@given(st.data())
def test_reply_encode_frame_parse_round_trip(data: st.DataObject) -> None:
    command = data.draw(st.sampled_from(_COMMANDS))
    reply = data.draw(_reply_for(command))
    (line,) = LineFramer().feed(encode_reply(reply))
    assert parse_reply(line, command) == reply


@settings(max_examples=150)
@given(st.lists(st.binary(max_size=80), max_size=8), st.integers(1, 64))
def test_any_bytes_yield_lines_or_typed_errors(chunks: list[bytes], max_line: int) -> None:
    framer = LineFramer(max_line=max_line)
    for chunk in chunks:
        for item in framer.feed(chunk):
            assert isinstance(item, str | kp.FramingError)
            if isinstance(item, str):
                assert item and len(item) <= max_line and item.isascii()
                # ... and whatever the line, both parsers answer with a value or a typed error.
                for command in _COMMANDS:
                    with contextlib.suppress(kp.ReplyError):
                        assert isinstance(parse_reply(item, command), kp.Reply)
                with contextlib.suppress(UnknownCommand, InvalidArgument):
                    assert isinstance(parse_command(item), kp.Command)
        assert framer.pending <= max_line


_line_text = st.one_of(
    st.text(alphabet=st.characters(min_codepoint=0x20, max_codepoint=0x7E), max_size=40),
    st.from_regex(r"[a-z](,-?[0-9]{1,12}){0,9}", fullmatch=True),
    st.from_regex(r"[A-Z](,-?[0-9]{1,12}){0,5}", fullmatch=True),
)


@settings(max_examples=200)
@given(_line_text, st.sampled_from(_COMMANDS))
def test_any_line_parses_to_a_reply_or_a_typed_error(line: str, command: kp.Command) -> None:
    try:
        reply = parse_reply(line, command)
    except kp.ReplyError:
        return
    assert isinstance(reply, kp.Reply)
    assert encode_reply(reply) == line.encode() + b"\r\n"  # only canonical lines are accepted


@settings(max_examples=200)
@given(_line_text)
def test_any_line_parses_to_a_command_or_a_typed_error(line: str) -> None:
    try:
        command = parse_command(line)
    except (UnknownCommand, InvalidArgument):
        return
    assert isinstance(command, kp.Command)
