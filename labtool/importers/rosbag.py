"""ROS 1 bags and ROS 2 bags (sqlite3 or MCAP) into a session: the wheels and the ground truth.

Read with `rosbags` (pure Python, no ROS install): its `AnyReader` opens all three storage
formats, and uses the message definitions stored in the bag, or the standard ROS 2 types for
older ROS 2 bags that store none. One pass over the bag reads the two streams a calibration
needs:

- the wheels, from `sensor_msgs/JointState` positions (radians, two named joints) or from two
  integer fields of any message (raw encoder ticks, e.g. `data[0]` of a
  `std_msgs/Int32MultiArray`, or a custom type whose definition the bag holds);
- the ground truth, from a `PoseStamped`, `PoseWithCovarianceStamped`, `TransformStamped` or
  `nav_msgs/Odometry` topic (a motion-capture system, a camera tracker), or from one
  parent -> child transform on `/tf`.

Time is the header stamp by default (when the sensor saw it, not when the recorder got it),
or the bag's receive time with `stamps="receive"`. The floor plane is z up: the heading is
the quaternion's yaw, and a pose stream whose roll or pitch exceed a few degrees is refused
(ros_streams.MAX_TILT), since its yaw would not be the robot's heading. The messages are kept
raw while the bag is read (a ROS 1 bag straight from its chunks, ros1_chunks) and decoded per
stream afterwards (ros_streams, ros_wire). Every
failure the bag or the options can cause is a `BadInput` that names the topic, field or joint
at fault.
"""

from __future__ import annotations

from collections.abc import Collection, Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from labtool.errors import BadInput
from labtool.importers.recording import (
    NS,
    ImportResult,
    PhaseRequest,
    Recording,
    RobotDescription,
    WheelSeries,
    counts_from_angles,
    write_session,
)
from labtool.importers.ros1_chunks import has_index, raw_messages
from labtool.importers.ros_imu import IMU_TYPE, ImuStream, no_poses, onboard_imu
from labtool.importers.ros_streams import (
    JOINT_STATE,
    POSE_FIELDS,
    TF_TYPES,
    JointStream,
    PoseStream,
    Stream,
    TickStream,
    integer_fields,
    planar_poses,
)

TF_TOPICS = ("/tf",)


@dataclass(frozen=True)
class JointWheels:
    """Wheels from sensor_msgs/JointState positions of two named joints (radians)."""

    topic: str
    left: str
    right: str


@dataclass(frozen=True)
class TickWheels:
    """Wheels from two integer fields of one message (encoder counts), e.g. 'data[0]'."""

    topic: str
    left_field: str
    right_field: str
    ticks_per_rev: int | None = None  # None: the robot profile's


@dataclass(frozen=True)
class PoseTopic:
    topic: str


@dataclass(frozen=True)
class TfPair:
    parent: str
    child: str


@dataclass(frozen=True)
class BagSelection:
    """Which streams of the bag to read, and which clock."""

    wheels: JointWheels | TickWheels
    truth: PoseTopic | TfPair | None  # None: no poses, the gyro (`imu`) is the reference
    stamps: str = "header"  # "header" or "receive"
    imu: str | None = None  # a sensor_msgs/Imu topic: the robot's gyro (ros_imu)


# --------------------------------------------------------------------------- opening


def bag_format(bag: Path) -> str:
    """'ros1', 'ros2-sqlite3' or 'ros2-mcap' (from the names; the reader checks the content)."""
    if bag.suffix == ".bag":
        return "ros1"
    names = [p.suffix for p in bag.iterdir()] if bag.is_dir() else [bag.suffix]
    if ".mcap" in names:
        return "ros2-mcap"
    if ".db3" in names:
        return "ros2-sqlite3"
    return "ros2"


def _why(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or exc.__class__.__name__
    return text if len(text) <= 160 else text[:157] + "..."


@contextmanager
def open_bag(bag: Path) -> Iterator[Any]:
    """An open rosbags AnyReader; a missing, foreign or damaged file is a BadInput."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    if not bag.exists():
        raise BadInput(
            f"{bag}: no such bag; give a ROS 1 .bag file or a ROS 2 bag folder (or its .db3/.mcap)"
        )
    try:
        reader = AnyReader([bag], default_typestore=get_typestore(Stores.LATEST))
        reader.open()
    except Exception as exc:  # rosbags fails in many ways on a foreign or damaged file; each means that
        raise BadInput(f"{bag}: not a readable ROS bag ({_why(exc)})") from None
    try:
        yield reader
    finally:
        with suppress(Exception):
            reader.close()


def _raw_messages(reader: Any, connections: list[Any], bag: Path) -> Iterator[tuple[Any, int, bytes]]:
    """(connection, receive time ns, raw bytes) in bag order; a damaged stretch is a BadInput."""
    # One bag: its own reader, without AnyReader's merge of several (a microsecond per message).
    source = reader.readers[0] if len(reader.readers) == 1 else reader
    try:
        if has_index(source):  # ROS 1: straight from the chunks, at the offsets of the bag's index
            yield from raw_messages(source, connections)
        else:
            yield from source.messages(connections=connections)
    except Exception as exc:  # the chunk, page or record at fault: the bag is damaged there
        raise BadInput(
            f"{bag}: damaged, a message cannot be read ({_why(exc)}); re-record it or repair it "
            "(`ros2 bag reindex`, `rosbag reindex`)"
        ) from None


def _messages(reader: Any, connections: list[Any], bag: Path) -> Iterator[tuple[Any, int, Any]]:
    """(connection, receive time ns, message): for the few messages a listing looks at."""
    for conn, receive_ns, raw in _raw_messages(reader, connections, bag):
        try:
            msg = reader.deserialize(raw, conn.msgtype)
        except Exception as exc:  # rosbags' error for bytes that are not the type
            raise BadInput(f"{bag}: a {conn.topic} message cannot be decoded ({_why(exc)})") from None
        yield conn, receive_ns, msg


def _same_topic(a: str, b: str) -> bool:
    return a.lstrip("/") == b.lstrip("/")


def _connections(
    reader: Any, topic: str, bag: Path, accepted: Collection[str] | None, option: str
) -> list[Any]:
    conns = [c for c in reader.connections if _same_topic(c.topic, topic)]
    if not conns:
        topics = sorted({c.topic for c in reader.connections})
        raise BadInput(
            f"{bag} has no topic {topic} (it has: {', '.join(topics) or 'none'}); "
            f"`labtool import rosbag {bag} --list` shows what each option takes"
        )
    for conn in conns:
        if accepted is not None and conn.msgtype not in accepted:
            raise BadInput(
                f"{topic} carries {conn.msgtype}, which {option} does not take "
                f"(it takes {', '.join(sorted(accepted))})"
            )
        if conn.msgtype not in reader.typestore.fielddefs:
            raise BadInput(
                f"{topic}: its type {conn.msgtype} is not defined in the bag nor a standard ROS 2 "
                "message, so it cannot be read; record the bag with message definitions (ROS 2 Iron "
                "or later stores them)"
            )
    return conns


def _has_header(reader: Any, msgtype: str) -> bool:
    return any(name == "header" for name, _ in reader.typestore.fielddefs[msgtype][1])


def _in_time_order(t: np.ndarray, *columns: np.ndarray) -> tuple[np.ndarray, ...]:
    """Samples sorted by stamp; of samples with the same stamp the first is kept."""
    order = np.argsort(t, kind="stable")
    t = t[order]
    keep = np.concatenate(([True], np.diff(t) != 0)) if t.size else np.zeros(0, dtype=bool)
    return (t[keep], *(c[order][keep] for c in columns))


# --------------------------------------------------------------------------- reading


@dataclass
class _Plan:
    """The connections to read and the stream each one feeds."""

    wheels: JointStream | TickStream
    truth: PoseStream | None
    imu: ImuStream | None = None
    feeds: dict[tuple[str, int], Stream] = field(default_factory=dict)
    connections: list[Any] = field(default_factory=list)
    types: dict[str, str] = field(default_factory=dict)
    topics: dict[str, str] = field(default_factory=dict)


def _wheel_stream(reader: Any, bag: Path, sel: BagSelection) -> tuple[list[Any], JointStream | TickStream]:
    src = sel.wheels
    if isinstance(src, JointWheels):
        if src.left == src.right:
            raise BadInput("--left-joint and --right-joint name the same joint; give the two wheels' joints")
        conns = _connections(reader, src.topic, bag, {JOINT_STATE}, "--joints")
        return conns, JointStream(conns[0].topic, src.left, src.right, sel.stamps)
    conns = _connections(reader, src.topic, bag, None, "--ticks")
    fields = (src.left_field, src.right_field)
    return conns, TickStream(conns[0].topic, fields, sel.stamps, conns[0].msgtype, reader.typestore.fielddefs)


def _truth_stream(reader: Any, bag: Path, sel: BagSelection) -> tuple[list[Any], PoseStream]:
    if isinstance(sel.truth, PoseTopic):
        conns = _connections(reader, sel.truth.topic, bag, set(POSE_FIELDS), "--pose")
        return conns, PoseStream(conns[0].topic, sel.stamps)
    conns = [c for c in reader.connections if c.msgtype in TF_TYPES and c.topic in TF_TOPICS]
    if not conns:
        raise BadInput(
            f"{bag} has no /tf topic (tf2_msgs/TFMessage); give the ground truth with --pose TOPIC"
        )
    for conn in conns:
        _connections(reader, conn.topic, bag, set(TF_TYPES), "--tf")
    pair = (sel.truth.parent.lstrip("/"), sel.truth.child.lstrip("/"))
    return conns, PoseStream("/tf", sel.stamps, pair)


def _plan(reader: Any, bag: Path, sel: BagSelection) -> _Plan:
    if sel.stamps not in ("header", "receive"):
        raise BadInput(f"--stamps {sel.stamps!r}: choose header or receive")
    wconns, wheels = _wheel_stream(reader, bag, sel)
    tconns, truth = _truth_stream(reader, bag, sel) if sel.truth is not None else ([], None)
    iconns = _connections(reader, sel.imu, bag, {IMU_TYPE}, "--imu") if sel.imu else []
    if sel.stamps == "header":
        # A transform on /tf carries its own header; every other stream needs one in its type.
        for conn in [*wconns, *(c for c in tconns if c.msgtype not in TF_TYPES), *iconns]:
            if not _has_header(reader, conn.msgtype):
                raise BadInput(
                    f"{conn.topic} ({conn.msgtype}) has no header stamp; use --stamps receive (the bag's "
                    "receive times, for every stream)"
                )
    imu = ImuStream(iconns[0].topic, sel.stamps) if iconns else None
    plan = _Plan(wheels, truth, imu, connections=wconns + tconns + iconns)
    plan.feeds = {(c.topic, c.id): wheels for c in wconns} | {(c.topic, c.id): truth for c in tconns}
    plan.feeds |= {(c.topic, c.id): imu for c in iconns}
    plan.types = {"wheels": wconns[0].msgtype, "truth": tconns[0].msgtype if tconns else ""}
    plan.topics = {"wheels": wconns[0].topic, "truth": tconns[0].topic if tconns else ""}  # as spelt
    return plan


def read_bag(bag: Path, sel: BagSelection, known_ticks: int | None = None) -> Recording:
    """The wheels and the ground truth of a bag, as a `Recording` (counts and planar poses)."""
    bag = Path(bag)
    if isinstance(sel.wheels, TickWheels) and not (sel.wheels.ticks_per_rev or known_ticks):
        raise BadInput("--ticks needs --ticks-per-rev N (encoder counts per wheel revolution) or a --profile")
    with open_bag(bag) as reader:
        plan = _plan(reader, bag, sel)
        feeds = plan.feeds
        for conn, receive_ns, raw in _raw_messages(reader, plan.connections, bag):
            feeds[(conn.topic, conn.id)].add(raw, receive_ns, conn.msgtype)
        ros1 = not reader.is2
        t_w, left, right = plan.wheels.result(reader.typestore, ros1)
        t_p, values = plan.truth.result(reader.typestore, ros1) if plan.truth else no_poses()
        gyro = plan.imu.result(reader.typestore, ros1) if plan.imu else None
    t_w, left, right = _in_time_order(t_w, left, right)
    t_p, values = _in_time_order(t_p, values)
    notes: dict[str, Any] = {
        "kind": "rosbag",
        "bag": bag.name,
        "format": bag_format(bag),
        "stamps": sel.stamps,
    }
    if isinstance(sel.wheels, JointWheels):
        cl, cr, ticks, note = counts_from_angles(left, right, known_ticks)
        notes["wheels"] = {
            "topic": plan.topics["wheels"],
            "type": plan.types["wheels"],
            "left_joint": sel.wheels.left,
            "right_joint": sel.wheels.right,
            "counts": note,
        }
    else:
        cl, cr = left, right
        ticks = int(sel.wheels.ticks_per_rev or known_ticks or 0)
        notes["wheels"] = {
            "topic": plan.topics["wheels"],
            "type": plan.types["wheels"],
            "left_field": sel.wheels.left_field,
            "right_field": sel.wheels.right_field,
        }
    poses, counts = planar_poses(t_p, values, plan.truth.name if plan.truth else "")
    if isinstance(sel.truth, PoseTopic):
        notes["poses"] = {"topic": plan.topics["truth"], "type": plan.types["truth"], **counts}
    elif sel.truth is not None:
        notes["poses"] = {"tf": [sel.truth.parent, sel.truth.child], **counts}
    imu, pose_source = None, plan.truth.name if plan.truth else ""
    if plan.imu is not None and gyro is not None:
        imu, notes["imu"] = onboard_imu(gyro, plan.imu.name, plan.topics["wheels"])
        pose_source = pose_source or plan.imu.name
    rec = Recording(WheelSeries(t_w, cl, cr), poses, ticks, plan.wheels.name, pose_source, notes)
    return replace(rec, imu=imu)


def import_rosbag(
    bag: Path,
    out: Path,
    sel: BagSelection,
    robot: RobotDescription,
    request: PhaseRequest,
    distances: tuple[Any, ...] = (),
) -> ImportResult:
    """Read the bag and write the session folder `out` (which must not exist); `distances` are the
    tape-measured runs (`--distance`) recorded with it."""
    rec = read_bag(Path(bag), sel, robot.ticks_per_rev)
    return write_session(Path(out), rec, robot, request, {}, distances)


# --------------------------------------------------------------------------- listing


@dataclass(frozen=True)
class TopicEntry:
    topic: str
    msgtype: str
    count: int
    option: str  # the option that takes this topic, "" if none
    detail: str = ""  # joint names, frame pairs or integer fields


def _first_messages(reader: Any, conns: list[Any], bag: Path, n: int) -> list[Any]:
    out = []
    for _, _, msg in _messages(reader, conns, bag):
        out.append(msg)
        if len(out) >= n:
            break
    return out


def _entry(reader: Any, bag: Path, topic: str, conns: list[Any], count: int) -> TopicEntry:
    msgtype = conns[0].msgtype
    known = msgtype in reader.typestore.fielddefs
    if msgtype == JOINT_STATE:
        names = sorted({n for m in _first_messages(reader, conns, bag, 20) for n in m.name})
        return TopicEntry(topic, msgtype, count, "--joints", "joints: " + (", ".join(names) or "none"))
    if msgtype in POSE_FIELDS:
        return TopicEntry(topic, msgtype, count, "--pose")
    if msgtype == IMU_TYPE:
        return TopicEntry(topic, msgtype, count, "--imu", "the gyro's z rate (docs/onboard.md)")
    if msgtype in TF_TYPES:
        pairs = sorted(
            {
                (tr.header.frame_id.lstrip("/"), tr.child_frame_id.lstrip("/"))
                for m in _first_messages(reader, conns, bag, 200)
                for tr in m.transforms
            }
        )
        option = "--tf PARENT CHILD" if topic in TF_TOPICS else ""
        return TopicEntry(topic, msgtype, count, option, ", ".join(f"{a} -> {b}" for a, b in pairs))
    if not known:
        return TopicEntry(topic, msgtype, count, "", "type not defined in the bag: cannot be read")
    ints = integer_fields(reader.typestore.fielddefs, msgtype)
    if ints:
        return TopicEntry(topic, msgtype, count, "--ticks", "integer fields: " + ", ".join(ints))
    return TopicEntry(topic, msgtype, count, "")


def list_bag(bag: Path) -> dict[str, Any]:
    """What the bag holds: its format, span and, per topic, the type, count and option that takes it."""
    bag = Path(bag)
    with open_bag(bag) as reader:
        by_topic: dict[str, list[Any]] = {}
        for conn in reader.connections:
            by_topic.setdefault(conn.topic, []).append(conn)
        counts = {name: info.msgcount for name, info in reader.topics.items()}
        entries = [_entry(reader, bag, t, c, int(counts.get(t, 0))) for t, c in sorted(by_topic.items())]
        start, duration = reader.start_time, reader.duration
        if not entries:
            start = duration = 0
    return {
        "bag": str(bag),
        "format": bag_format(bag),
        "start_ns": int(start),
        "duration": duration / NS,
        "topics": [vars(e) for e in entries],
    }
