"""ROS 1 bags and ROS 2 bags (sqlite3 or MCAP) into a session: the wheels and the ground truth.

Read with `rosbags` (pure Python, no ROS install): its `AnyReader` opens all three storage
formats, and uses the message definitions stored in the bag, or the standard ROS 2 types for
older ROS 2 bags that store none. One pass over the bag reads the streams a calibration needs:

- the wheels, from `sensor_msgs/JointState` positions (radians, named joints) or velocities
  (rad/s, when the driver publishes no positions), from integer fields of any message (raw
  encoder ticks, e.g. `data[0]` of a `std_msgs/Int32MultiArray`), or from speed fields of any
  message, one topic for all wheels or one per wheel (e.g. `Header` + `float64 rpm`). Several
  wheels per side (a four-wheel or skid-steer robot) are averaged into the side's effective
  wheel; speeds are integrated to angles on their stamps (trapezoid rule);
- the ground truth, from a `PoseStamped`, `PoseWithCovarianceStamped`, `TransformStamped` or
  `nav_msgs/Odometry` topic (a motion-capture system, a camera tracker), or from one
  parent -> child transform on `/tf`.

Time is the header stamp by default (when the sensor saw it, not when the recorder got it),
or the bag's receive time with `stamps="receive"`. The floor need not be the frame's x-y
plane: it is fitted to the poses' positions and the heading is the robot's forward axis seen
in it (floor_frame), for z-up and y-up frames and rigid bodies defined a few degrees off the
robot. The messages are kept raw while the bag is read (a ROS 1 bag straight from its chunks,
ros1_chunks) and decoded per stream afterwards (ros_streams, ros_wire). Every failure the bag
or the options can cause is a `BadInput` that names the topic, field or joint at fault.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from labtool.errors import BadInput
from labtool.importers.gyro import without_poses
from labtool.importers.recording import (
    NS,
    ImportResult,
    PhaseRequest,
    Recording,
    RobotDescription,
    WheelSeries,
    averaged_wheels,
    counts_from_angles,
    write_session,
)
from labtool.importers.ros1_chunks import has_index, raw_messages
from labtool.importers.ros_imu import IMU_TYPE, ImuStream, onboard_imu
from labtool.importers.ros_streams import (
    JOINT_STATE,
    POSE_FIELDS,
    TF_TYPES,
    FieldStream,
    JointStream,
    PoseStream,
    Stream,
    integer_fields,
    planar_poses,
)
from labtool.importers.summed_counts import summed_counts
from labtool.importers.wheel_speeds import SPEED_UNITS, integrate_speeds

TF_TOPICS = ("/tf",)
# When the wheels and the poses do not overlap: what this importer's options offer.
CLOCK_HINT = (
    "record both at once, or compare their clocks (--stamps receive uses the bag's receive times instead "
    "of the header stamps)"
)


def _names(value: str | tuple[str, ...]) -> tuple[str, ...]:
    """'a,b' or ('a', 'b') -> ('a', 'b'): the wheels of one side."""
    parts = value.split(",") if isinstance(value, str) else list(value)
    return tuple(p.strip() for p in parts if p.strip())


def signed(name: str) -> tuple[str, float]:
    """'-name' -> ('name', -1.0): a wheel whose number runs backwards (a motor mounted mirrored)."""
    return (name[1:], -1.0) if name.startswith("-") else (name, 1.0)


@dataclass(frozen=True)
class JointWheels:
    """Wheels from sensor_msgs/JointState positions (rad) or, without positions, velocities (rad/s).

    `left` and `right` name one joint each, or several ('a,b'), whose mean is the side's wheel.
    """

    topic: str
    left: str | tuple[str, ...]
    right: str | tuple[str, ...]

    def sides(self) -> tuple[tuple[str, ...], tuple[str, ...]]:
        return _names(self.left), _names(self.right)


@dataclass(frozen=True)
class TickWheels:
    """Wheels from integer fields of one message (encoder counts), e.g. 'data[0]' or 'data[0],data[2]'."""

    topic: str
    left_field: str | tuple[str, ...]
    right_field: str | tuple[str, ...]
    ticks_per_rev: int | None = None  # None: the robot profile's

    def sides(self) -> tuple[tuple[str, ...], tuple[str, ...]]:
        return _names(self.left_field), _names(self.right_field)


@dataclass(frozen=True)
class SpeedWheels:
    """Wheels from speed fields: of one topic ('motor_states[0].rpm'), or one per wheel ('/m1:rpm')."""

    topic: str | None
    left_field: str | tuple[str, ...]
    right_field: str | tuple[str, ...]
    unit: str = "rad/s"  # a key of wheel_speeds.SPEED_UNITS
    mean_before: bool = False  # each speed is the mean over the step before its stamp

    def sides(self) -> tuple[tuple[str, ...], tuple[str, ...]]:
        return _names(self.left_field), _names(self.right_field)

    def where(self, spec: str) -> tuple[str, str]:
        """(topic, field) of one wheel's spec, 'TOPIC:FIELD' or a field of `topic`."""
        if ":" in spec:
            topic, _, name = spec.rpartition(":")
            return topic, name
        if not self.topic:
            raise BadInput(
                f"--left-field/--right-field {spec!r}: give its topic as TOPIC:FIELD, or the topic of "
                "every wheel with --speeds TOPIC"
            )
        return self.topic, spec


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

    wheels: JointWheels | TickWheels | SpeedWheels
    truth: PoseTopic | TfPair | None  # None: no poses, the gyro (`imu`) is the reference
    stamps: str = "header"  # "header" or "receive"
    up: str | None = None  # the pose frame's height axis; None: found from the data
    gear_ratio: float = 1.0  # motor turns per wheel turn, where the joint or speed is the motor's
    pose_source: str = "camera"  # what made the poses (`--pose-source`, the manifest's pose_source)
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


def _in_time_order(t: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Wheel samples sorted by stamp; of samples with the same stamp the first is kept (and counted):
    an angle has one value at one time, and a speed's integral needs a step of time."""
    order = np.argsort(t, kind="stable")
    t, values = t[order], values[order]
    keep = np.concatenate(([True], np.diff(t) != 0)) if t.size else np.zeros(0, dtype=bool)
    return t[keep], values[keep], int(t.size - np.count_nonzero(keep))


def _pose_order(t: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray, dict[str, int]]:
    """Poses sorted by stamp, every one kept as recorded, and what the recorder repeated.

    A publisher that resends its last pose repeats a frame (the same numbers, a new stamp, or the
    same stamp); a frozen tracker does it for seconds. The estimation's preparation collapses them;
    here they are counted. Of samples with one stamp the bag's order is kept, so the time column
    never runs backwards (docs/session-format.md).
    """
    order = np.argsort(t, kind="stable")
    t, values = t[order], values[order]
    same_stamp = np.diff(t) == 0
    same_values = np.all(values[1:] == values[:-1], axis=1)
    counts = {
        "poses_repeated": int(np.count_nonzero(same_values)),
        "poses_duplicate_stamps": int(np.count_nonzero(same_stamp)),
        "poses_duplicate_stamps_differing": int(np.count_nonzero(same_stamp & ~same_values)),
    }
    return t, values, counts


# --------------------------------------------------------------------------- reading


@dataclass(frozen=True)
class _WheelColumn:
    """One wheel: the stream that carries it, its column there, its side and its sign."""

    stream: int
    column: int
    side: str  # "left" or "right"
    sign: float
    name: str


@dataclass
class _Plan:
    """The connections to read and the stream each one feeds."""

    wheel_streams: list[JointStream | FieldStream]
    wheels: list[_WheelColumn]
    truth: PoseStream | None
    imu: ImuStream | None = None
    feeds: dict[tuple[str, int], Stream] = field(default_factory=dict)
    connections: list[Any] = field(default_factory=list)
    types: dict[str, str] = field(default_factory=dict)
    topics: dict[str, str] = field(default_factory=dict)


def _sides(sel: BagSelection, option: str) -> list[tuple[str, str, float]]:
    """(side, name, sign) of every wheel; BadInput for an empty side or a wheel named twice."""
    left, right = sel.wheels.sides()
    if not left or not right:
        raise BadInput(f"{option} needs at least one wheel per side (--left-{{joint,field}} and --right-...)")
    out = [("left", *signed(n)) for n in left] + [("right", *signed(n)) for n in right]
    names = [n for _, n, _ in out]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        what = "joint" if option == "--joints" else "field"
        raise BadInput(
            f"{', '.join(twice)}: the same {what} is named for two wheels; give each wheel's {what} once"
        )
    return out


def _wheel_streams(
    reader: Any, bag: Path, sel: BagSelection
) -> tuple[list[Any], list[JointStream | FieldStream], list[_WheelColumn]]:
    src = sel.wheels
    if isinstance(src, JointWheels):
        wheels = _sides(sel, "--joints")
        conns = _connections(reader, src.topic, bag, {JOINT_STATE}, "--joints")
        stream = JointStream(conns[0].topic, [n for _, n, _ in wheels], sel.stamps)
        cols = [_WheelColumn(0, i, side, sign, n) for i, (side, n, sign) in enumerate(wheels)]
        return conns, [stream], cols
    if isinstance(src, TickWheels):
        wheels = _sides(sel, "--ticks")
        conns = _connections(reader, src.topic, bag, None, "--ticks")
        fields = [n for _, n, _ in wheels]
        stream = FieldStream(
            conns[0].topic, fields, sel.stamps, conns[0].msgtype, reader.typestore.fielddefs, integer=True
        )
        cols = [_WheelColumn(0, i, side, sign, n) for i, (side, n, sign) in enumerate(wheels)]
        return conns, [stream], cols
    wheels = _sides(sel, "--speeds")
    by_topic: dict[str, list[tuple[str, str, float, str]]] = {}
    for side, spec, sign in wheels:
        topic, name = src.where(spec)
        by_topic.setdefault(topic, []).append((side, name, sign, spec))
    all_conns: list[Any] = []
    streams: list[JointStream | FieldStream] = []
    cols: list[_WheelColumn] = []
    for topic, items in by_topic.items():
        conns = _connections(reader, topic, bag, None, "--speeds")
        stream = FieldStream(
            conns[0].topic,
            [name for _, name, _, _ in items],
            sel.stamps,
            conns[0].msgtype,
            reader.typestore.fielddefs,
            integer=False,
        )
        cols += [
            _WheelColumn(len(streams), i, side, sign, spec) for i, (side, _, sign, spec) in enumerate(items)
        ]
        streams.append(stream)
        all_conns += conns
    return all_conns, streams, cols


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
    if not (math.isfinite(sel.gear_ratio) and sel.gear_ratio > 0):
        raise BadInput(
            f"--gear-ratio {sel.gear_ratio:g}: give the motor's turns per wheel turn, a positive number"
        )
    if isinstance(sel.wheels, TickWheels) and sel.gear_ratio != 1.0:
        raise BadInput(
            "--ticks takes no --gear-ratio: give --ticks-per-rev as the counts per wheel revolution (the "
            "motor encoder's counts times the gear ratio)"
        )
    if isinstance(sel.wheels, SpeedWheels) and sel.wheels.unit not in SPEED_UNITS:
        raise BadInput(f"--speed-unit {sel.wheels.unit!r}: choose one of {', '.join(SPEED_UNITS)}")
    wconns, streams, cols = _wheel_streams(reader, bag, sel)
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
    plan = _Plan(streams, cols, truth, imu, connections=wconns + tconns + iconns)
    by_topic = {s.name.lstrip("/"): s for s in streams}
    plan.feeds = {(c.topic, c.id): by_topic[c.topic.lstrip("/")] for c in wconns}
    plan.feeds |= {(c.topic, c.id): truth for c in tconns if truth is not None}
    plan.feeds |= {(c.topic, c.id): imu for c in iconns if imu is not None}
    plan.types = {"wheels": wconns[0].msgtype, "truth": tconns[0].msgtype if tconns else ""}
    plan.topics = {"wheels": wconns[0].topic, "truth": tconns[0].topic if tconns else ""}  # as spelt
    return plan


def _side_mean(values: list[np.ndarray]) -> np.ndarray:
    return values[0] if len(values) == 1 else np.mean(values, axis=0)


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
        rows = [s.result(reader.typestore, ros1) for s in plan.wheel_streams]
        if plan.truth is None:  # the onboard procedure: the gyro is the only reference
            wheels, ticks, notes = _read_wheels(bag, plan, sel, rows, known_ticks)
            imu, notes["imu"] = onboard_imu(plan.imu.result(reader.typestore, ros1), plan.imu.name)
            return without_poses(wheels, ticks, notes, _wheel_source(plan), imu, plan.imu.name)
        t_p, values = plan.truth.result(reader.typestore, ros1)
        gyro = plan.imu.result(reader.typestore, ros1) if plan.imu is not None else None
    t_p, values, repeats = _pose_order(t_p, values)
    wheels, ticks, notes = _read_wheels(bag, plan, sel, rows, known_ticks)
    poses, levelled = planar_poses(t_p, values, plan.truth.name, sel.up)
    if levelled is None:  # positions without a heading
        placed = int(np.count_nonzero(poses.status == "ok"))
        counts = {"poses_without_heading": placed, "poses_invalid": int(poses.t.size - placed), **repeats}
    else:
        counts = {
            "poses_tilted_rejected": levelled.tilt_rejected,
            "poses_off_plane_rejected": levelled.off_plane_rejected,
            "poses_invalid": levelled.invalid,
            **repeats,
        }
    if isinstance(sel.truth, PoseTopic):
        notes["poses"] = {"topic": plan.topics["truth"], "type": plan.types["truth"], **counts}
    else:
        notes["poses"] = {"tf": [sel.truth.parent, sel.truth.child], **counts}
    if levelled is not None:
        notes["floor_frame"] = levelled.as_source()
    rec = Recording(wheels, poses, ticks, _wheel_source(plan), plan.truth.name, notes)
    if gyro is not None and plan.imu is not None:  # the gyro beside the ground truth
        imu, notes["imu"] = onboard_imu(gyro, plan.imu.name)
        rec = replace(rec, imu=imu)
    return rec


def _read_wheels(
    bag: Path, plan: _Plan, sel: BagSelection, rows: list[tuple[np.ndarray, np.ndarray]], known: int | None
) -> tuple[WheelSeries, int, dict[str, Any]]:
    """The side means of the wheel streams' rows put in time order, their ticks_per_rev, and the
    manifest's source notes so far (the bag, the stamps, `wheels`): with poses or without."""
    duplicates = 0
    ordered = []
    for t, v in rows:
        t, v, d = _in_time_order(t, v)
        ordered.append((t, v))
        duplicates += d
    notes: dict[str, Any] = {"kind": "rosbag", "bag": bag.name, "format": bag_format(bag)}
    notes["stamps"] = sel.stamps
    t_w, cl, cr, ticks, wheel_notes = _wheels(plan, sel, ordered, known)
    notes["wheels"] = {"topic": plan.topics["wheels"], "type": plan.types["wheels"], **wheel_notes}
    notes["wheels"]["duplicate_stamps_dropped"] = duplicates
    return WheelSeries(t_w, cl, cr), ticks, notes


def _wheel_source(plan: _Plan) -> str:
    return ", ".join(sorted({s.name for s in plan.wheel_streams}))


def _wheels(
    plan: _Plan, sel: BagSelection, rows: list[tuple[np.ndarray, np.ndarray]], known_ticks: int | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, dict[str, Any]]:
    """(stamps, left counts, right counts, ticks_per_rev, manifest notes) of the side means."""
    src = sel.wheels
    left = [w for w in plan.wheels if w.side == "left"]
    right = [w for w in plan.wheels if w.side == "right"]
    k = math.lcm(len(left), len(right))
    notes: dict[str, Any] = {}
    key = "joint" if isinstance(src, JointWheels) else "field"
    notes[f"left_{key}"] = ",".join(_names(src.left if key == "joint" else src.left_field))
    notes[f"right_{key}"] = ",".join(_names(src.right if key == "joint" else src.right_field))
    if isinstance(src, TickWheels):
        t, v = rows[0]
        side = {w.name: (v[:, w.column] * w.sign).astype(np.int64) for w in plan.wheels}
        cl = summed_counts([side[w.name] for w in left], k)
        cr = summed_counts([side[w.name] for w in right], k)
        ticks = int(src.ticks_per_rev or known_ticks or 0) * k
        if k > 1:
            notes["counts"] = f"the sums of each side's counts, in {ticks} counts per revolution (their mean)"
        notes |= averaged_wheels(len(left), len(right), summed=True)
        return t, cl, cr, ticks, notes
    quantity = "position"
    if isinstance(src, JointWheels):
        quantity = plan.wheel_streams[0].quantity or "position"
        notes["quantity"] = quantity
    else:
        quantity = "velocity"
        notes["speed_unit"] = src.unit
    scale = 1.0 / sel.gear_ratio
    if sel.gear_ratio != 1.0:
        notes["gear_ratio"] = sel.gear_ratio
    if quantity == "position":
        t, v = rows[0]
        angles = {w.name: v[:, w.column] * (w.sign * scale) for w in plan.wheels}
        al = _side_mean([angles[w.name] for w in left])
        ar = _side_mean([angles[w.name] for w in right])
        fine = known_ticks * k if known_ticks and sel.gear_ratio == 1.0 else None
        cl, cr, ticks, note = counts_from_angles(al, ar, fine)
        notes["counts"] = note
        # Whole steps of the wheels' encoders are their counts, summed; other angles are rounded once.
        notes |= averaged_wheels(len(left), len(right), summed=ticks == fine)
        return t, cl, cr, ticks, notes
    # Speeds: each wheel integrated on its own stamps, then all on the first left wheel's stamps.
    unit = SPEED_UNITS[src.unit] if isinstance(src, SpeedWheels) else 1.0
    mean_before = isinstance(src, SpeedWheels) and src.mean_before
    integrated = {}
    for w in plan.wheels:
        t, v = rows[w.stream]
        if t.size < 2:
            raise BadInput(f"{plan.wheel_streams[w.stream].name} holds {t.size} speed reading(s) of {w.name}")
        speed = v[:, w.column] * (w.sign * unit * scale)
        integrated[w.name] = (t, integrate_speeds((t - t[0]) / NS, speed, mean_before))
    base = integrated[left[0].name][0]
    start = max(int(t[0]) for t, _ in integrated.values())
    stop = min(int(t[-1]) for t, _ in integrated.values())
    base = base[(base >= start) & (base <= stop)]
    if base.size < 2:
        raise BadInput(
            "the wheels' speed topics do not overlap in time; record them together (--list shows each "
            "topic's count)"
        )

    def on_base(w: _WheelColumn) -> np.ndarray:
        t, result = integrated[w.name]
        return np.interp(base.astype(float), t.astype(float), result.angle)

    al = _side_mean([on_base(w) for w in left])
    ar = _side_mean([on_base(w) for w in right])
    cl, cr, ticks, note = counts_from_angles(al, ar, None)
    # Per second, whatever each wheel's rate: the mean of n independent walks adds 1/n² of their sum.
    per_side = {
        side: float(np.sum([integrated[w.name][1].variance_per_s for w in group]) / len(group) ** 2)
        for side, group in (("left", left), ("right", right))
    }
    dt = np.diff(base) / NS
    notes["counts"] = note
    notes |= averaged_wheels(len(left), len(right), summed=False)  # the mean angle, rounded once
    notes["integration"] = {
        "rule": (
            "rectangle (each speed the mean over the step before its stamp)" if mean_before else "trapezoid"
        )
        + " on each wheel's stamps, then interpolated to the first left wheel's stamps",
        "step_s": float(np.median(dt)),
        "walk_variance_rad2_per_s": per_side,
        "speed_resolution_rad_s": {w.name: integrated[w.name][1].resolution for w in plan.wheels},
        "note": "the angle error of integrated speeds is a random walk: each second adds this variance",
    }
    return base, cl, cr, ticks, notes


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
    return write_session(
        Path(out),
        rec,
        robot,
        request,
        {},
        pose_kind=sel.pose_source,
        distances=distances,
        clock_hint=CLOCK_HINT,
    )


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
