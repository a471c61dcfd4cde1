"""The streams a calibration reads from ROS messages: the wheels and the ground truth.

Each stream collects the raw messages of its topic while the bag is read, then decodes them:
in bulk, at byte offsets proven on a reference message (`ros_wire`), for every message laid
out as one of a few references, and one message at a time for the rest (a JointState of
another publisher, a /tf message of another layout). Both paths give the same rows:
a stamp in integer nanoseconds and the stream's numbers. What a stream cannot find (a joint, a
field, a transform) is a `BadInput` naming it and listing what the topic does hold.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from labtool.errors import BadInput
from labtool.importers import ros_wire
from labtool.importers.floor_frame import LevelledPoses, level
from labtool.importers.recording import NS, PoseSeries

JOINT_STATE = "sensor_msgs/msg/JointState"
TF_TYPES = ("tf2_msgs/msg/TFMessage", "tf/msg/tfMessage")

# Where each accepted pose type keeps its position and orientation.
POSE_FIELDS: dict[str, str] = {
    "geometry_msgs/msg/PoseStamped": "pose",
    "geometry_msgs/msg/PoseWithCovarianceStamped": "pose.pose",
    "geometry_msgs/msg/TransformStamped": "transform",
    "nav_msgs/msg/Odometry": "pose.pose",
}

MAX_LAYOUTS = 4  # references tried for the bulk path before the rest is decoded one by one
REFERENCE_SEARCH = 200  # messages looked at to find a reference
INTEGER_KINDS = frozenset({"int8", "int16", "int32", "int64", "uint8", "uint16", "uint32", "uint64", "byte"})


def pose_paths(msgtype: str) -> list[str]:
    """x, y, z and the quaternion of a pose type, as field paths."""
    base = POSE_FIELDS[msgtype]
    pos, rot = (
        ("translation", "rotation") if msgtype.endswith("TransformStamped") else ("position", "orientation")
    )
    return [*(f"{base}.{pos}.{c}" for c in "xyz"), *(f"{base}.{rot}.{c}" for c in "xyzw")]


class Stream:
    """Raw messages of one stream, decoded at the end into (stamps ns, values)."""

    width = 0  # numbers per row

    def __init__(self, name: str, stamps: str) -> None:
        self.name = name
        self.stamps = stamps
        self.raws: list[bytes] = []
        self.receive: list[int] = []
        self.types: list[str] = []

    def add(self, raw: bytes, receive_ns: int, msgtype: str) -> None:
        self.raws.append(raw)
        self.receive.append(receive_ns)
        self.types.append(msgtype)

    # -- what subclasses say about a message
    def fields(self, msg: Any, msgtype: str) -> list[str] | None:
        """Paths of the stamp (with header stamps) and the numbers in messages laid out as `msg`.

        None: `msg` holds nothing for this stream, or only `values` can read it.
        """
        return None

    def _stamped(self, paths: list[str], header: str = "header") -> list[str]:
        stamp = [f"{header}.stamp.sec", f"{header}.stamp.nanosec"] if self.stamps == "header" else []
        return stamp + paths

    def values(self, msg: Any, msgtype: str, receive_ns: int) -> tuple[int, list[float]] | None:
        """(stamp ns, numbers) of one message, or None when it holds nothing for this stream."""
        raise NotImplementedError

    def stamp(self, msg: Any, receive_ns: int) -> int:
        if self.stamps == "receive":
            return receive_ns
        s = msg.header.stamp
        return int(s.sec) * NS + int(s.nanosec)

    # -- decoding
    def rows(self, typestore: Any, ros1: bool) -> tuple[np.ndarray, np.ndarray]:
        """(stamps ns, values (n, width)) of the messages that hold this stream, in bag order."""
        n = len(self.raws)
        t = np.zeros(n, dtype=np.int64)
        vals = np.full((n, self.width), np.nan)
        have = np.zeros(n, dtype=bool)
        types = np.array(self.types)
        receive = np.array(self.receive, dtype=np.int64)
        deserialize = typestore.deserialize_ros1 if ros1 else typestore.deserialize_cdr
        for msgtype in sorted(set(self.types)):
            pending = np.flatnonzero(types == msgtype)
            for _ in range(MAX_LAYOUTS):
                found = self._bulk(typestore, ros1, msgtype, pending, deserialize)
                if found is None:
                    break
                done, stamps, numbers = found
                idx = pending[done]
                t[idx] = receive[idx] if stamps is None else stamps
                vals[idx] = numbers
                have[idx] = True
                pending = pending[~done]
                if not pending.size:
                    break
            for i in pending:
                row = self.values(self._message(deserialize, i, msgtype), msgtype, int(receive[i]))
                if row is not None:
                    t[i], vals[i] = row[0], row[1]
                    have[i] = True
        t, vals = t[have], vals[have]
        if self.stamps == "header" and t.size and not t.any():
            raise BadInput(
                f"the header stamps of {self.name} are all zero (its publisher does not set them); "
                "use --stamps receive"
            )
        return t, vals

    def _message(self, deserialize: Any, i: int, msgtype: str) -> Any:
        try:
            return deserialize(self.raws[i], msgtype)
        except Exception as exc:  # rosbags' SerdeError, or worse on damaged bytes
            raise BadInput(
                f"{self.name}: message {i + 1} cannot be decoded as {msgtype} ({exc}); the bag is damaged "
                "there, or the type definition it stores is not the one its publisher used"
            ) from None

    def _bulk(
        self, typestore: Any, ros1: bool, msgtype: str, pending: np.ndarray, deserialize: Any
    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray] | None:
        for i in pending[:REFERENCE_SEARCH]:
            paths = self.fields(self._message(deserialize, i, msgtype), msgtype)
            if paths is not None:
                break
        else:
            return None
        stamped = self.stamps == "header"
        layout = ros_wire.find_layout(typestore, msgtype, ros1, self.raws[i], paths)
        if layout is None:
            return None
        done, cols = ros_wire.decode(layout, [self.raws[j] for j in pending])
        stamps = cols[0].astype(np.int64) * NS + cols[1].astype(np.int64) if stamped else None
        numbers = np.column_stack([c.astype(float) for c in cols[2 if stamped else 0 :]])
        return done, stamps, numbers


class JointStream(Stream):
    """Named joints' positions (rad) of sensor_msgs/JointState messages that name them all.

    A JointState that carries no positions but velocities (a driver that reports wheel speeds)
    is read for its velocities (rad/s): `quantity` says which, decided by the first message that
    names every joint, and messages of the other kind are skipped.
    """

    def __init__(self, topic: str, joints: list[str], stamps: str) -> None:
        super().__init__(topic, stamps)
        self.joints = list(joints)
        self.width = len(self.joints)
        self.joints_seen: set[str] = set()
        self.quantity: str | None = None  # "position" or "velocity"

    def _index(self, msg: Any) -> list[int] | None:
        names = list(msg.name)
        self.joints_seen.update(names)
        if any(j not in names for j in self.joints):
            return None
        if self.quantity is None:
            if len(msg.position) == len(names):
                self.quantity = "position"
            elif len(msg.velocity) == len(names):
                self.quantity = "velocity"
            else:
                return None
        values = msg.position if self.quantity == "position" else msg.velocity
        if len(values) != len(names):
            return None
        return [names.index(j) for j in self.joints]

    def fields(self, msg: Any, msgtype: str) -> list[str] | None:
        idx = self._index(msg)
        return None if idx is None else self._stamped([f"{self.quantity}[{i}]" for i in idx])

    def values(self, msg: Any, msgtype: str, receive_ns: int) -> tuple[int, list[float]] | None:
        idx = self._index(msg)
        if idx is None:
            return None
        values = msg.position if self.quantity == "position" else msg.velocity
        return self.stamp(msg, receive_ns), [float(values[i]) for i in idx]

    def result(self, typestore: Any, ros1: bool) -> tuple[np.ndarray, np.ndarray]:
        """(stamps ns, values (n, joints)) of the messages that hold every joint, finite."""
        t, v = self.rows(typestore, ros1)
        if not t.size:
            missing = [j for j in self.joints if j not in self.joints_seen]
            if missing:
                raise BadInput(
                    f"{self.name} has no joint '{missing[0]}' (its joints: "
                    f"{', '.join(sorted(self.joints_seen)) or 'none'}); give --left-joint and --right-joint "
                    "from these"
                )
            raise BadInput(
                f"{self.name} carries neither positions nor velocities for joints "
                f"{', '.join(repr(j) for j in self.joints)} (only names, or efforts); labtool needs the "
                "wheel angles or speeds"
            )
        good = np.all(np.isfinite(v), axis=1)
        return t[good], v[good]


def integer_fields(fielddefs: dict[str, Any], msgtype: str) -> list[str]:
    """The integer fields of a type, as --left-field/--right-field would name them ('data[i]')."""
    return _fields(fielddefs, msgtype, lambda kind: kind in INTEGER_KINDS)


def number_fields(fielddefs: dict[str, Any], msgtype: str) -> list[str]:
    """The numeric fields (integer or float) of a type, named as --left-field would take them."""
    return _fields(fielddefs, msgtype, lambda kind: kind in INTEGER_KINDS or str(kind).startswith("float"))


def _fields(
    fielddefs: dict[str, Any], msgtype: str, wanted: Callable[[Any], bool], prefix: str = "", depth: int = 0
) -> list[str]:
    """The fields of a type whose base kind is `wanted`, nested messages and arrays walked (headers
    and array layouts left out), named as the field options take them."""
    out: list[str] = []
    if depth > 4 or msgtype not in fielddefs:
        return out
    for name, (node, detail) in fielddefs[msgtype][1]:
        path = f"{prefix}{name}"
        kind = int(node)
        if kind == 1 and wanted(detail[0]):
            out.append(path)
        elif kind == 2 and detail not in ("std_msgs/msg/Header", "std_msgs/msg/MultiArrayLayout"):
            out.extend(_fields(fielddefs, detail, wanted, path + ".", depth + 1))
        elif kind in (3, 4):
            sub_kind, sub = detail[0]
            if int(sub_kind) == 1 and wanted(sub[0]):
                out.append(f"{path}[i]")
            elif int(sub_kind) == 2:
                out.extend(_fields(fielddefs, sub, wanted, f"{path}[i].", depth + 1))
    return out


class FieldStream(Stream):
    """Numeric fields of every message of a topic: encoder counts (`integer`) or wheel speeds."""

    def __init__(
        self, topic: str, fields: list[str], stamps: str, msgtype: str, fielddefs: dict, *, integer: bool
    ) -> None:
        super().__init__(topic, stamps)
        self.paths = list(fields)
        self.width = len(self.paths)
        self.msgtype = msgtype
        self.integer = integer
        self.known = integer_fields(fielddefs, msgtype) if integer else number_fields(fielddefs, msgtype)
        self.steps = []
        for f in self.paths:
            try:
                steps = ros_wire.parse_path(f)
            except ValueError:
                raise BadInput(
                    f"{f!r} is not a field path; write it as in the message, e.g. data[0] or left.ticks"
                ) from None
            kind = ros_wire.base_type(fielddefs, msgtype, steps)
            if kind is None:
                raise self._no_field(f)
            if kind not in INTEGER_KINDS and not kind.startswith("float"):
                what = "encoder counts" if integer else "a wheel speed"
                raise BadInput(f"{topic} field {f} is a {kind}, not a number; it needs {what}")
            self.steps.append(steps)

    def _no_field(self, f: str) -> BadInput:
        kind = "integer" if self.integer else "numeric"
        return BadInput(
            f"{self.name} ({self.msgtype}) has no field {f} (its {kind} fields: "
            f"{', '.join(self.known) or 'none'}); give --left-field and --right-field from these"
        )

    def _get(self, msg: Any) -> list[Any]:
        out = []
        for f, steps in zip(self.paths, self.steps, strict=True):
            try:
                out.append(ros_wire.get_field(msg, steps))
            except (AttributeError, IndexError, TypeError, KeyError):
                raise self._no_field(f) from None
        return out

    def fields(self, msg: Any, msgtype: str) -> list[str] | None:
        self._get(msg)  # a missing index is the user's error, said now
        return self._stamped(list(self.paths))

    def values(self, msg: Any, msgtype: str, receive_ns: int) -> tuple[int, list[float]] | None:
        return self.stamp(msg, receive_ns), [float(v) for v in self._get(msg)]

    def result(self, typestore: Any, ros1: bool) -> tuple[np.ndarray, np.ndarray]:
        """(stamps ns, values (n, fields)); counts must be whole numbers, speeds finite."""
        t, v = self.rows(typestore, ros1)
        if not t.size:
            raise BadInput(f"{self.name} holds no messages")
        if not self.integer:
            good = np.all(np.isfinite(v), axis=1)
            return t[good], v[good]
        for f, col in zip(self.paths, v.T, strict=True):
            bad = ~np.isfinite(col) | (col != np.round(col))
            if bad.any():
                raise BadInput(
                    f"{self.name} field {f} holds {col[np.argmax(bad)]!r}, not an integer count; --ticks "
                    "takes encoder counts (use --joints for wheel angles in radians, --speeds for speeds)"
                )
        return t, v


class PoseStream(Stream):
    """x, y, z and the quaternion of a pose topic, or of one parent -> child transform on /tf."""

    width = 7

    def __init__(self, name: str, stamps: str, pair: tuple[str, str] | None = None) -> None:
        super().__init__(name, stamps)
        self.pair = pair
        self.pairs_seen: set[tuple[str, str]] = set()

    def fields(self, msg: Any, msgtype: str) -> list[str] | None:
        if msgtype not in TF_TYPES:
            return self._stamped(pose_paths(msgtype))
        i = self._pair_index(msg)
        if i is None:
            return None
        paths = [f"transforms[{i}].{p}" for p in pose_paths("geometry_msgs/msg/TransformStamped")]
        return self._stamped(paths, f"transforms[{i}].header")

    def _pair_index(self, msg: Any) -> int | None:
        for i, tr in enumerate(msg.transforms):
            key = (tr.header.frame_id.lstrip("/"), tr.child_frame_id.lstrip("/"))
            if key == self.pair:
                return i
            if len(self.pairs_seen) < 50:
                self.pairs_seen.add(key)
        return None

    def values(self, msg: Any, msgtype: str, receive_ns: int) -> tuple[int, list[float]] | None:
        if msgtype not in TF_TYPES:
            paths = pose_paths(msgtype)
            return self.stamp(msg, receive_ns), [
                float(ros_wire.get_field(msg, ros_wire.parse_path(p))) for p in paths
            ]
        i = self._pair_index(msg)
        if i is None:
            return None
        tr = msg.transforms[i]
        p, q = tr.transform.translation, tr.transform.rotation
        return self.stamp(tr, receive_ns), [p.x, p.y, p.z, q.x, q.y, q.z, q.w]

    def result(self, typestore: Any, ros1: bool) -> tuple[np.ndarray, np.ndarray]:
        t, v = self.rows(typestore, ros1)
        if not t.size:
            if self.pair is not None:
                seen = ", ".join(f"{a} -> {b}" for a, b in sorted(self.pairs_seen)) or "none"
                raise BadInput(
                    f"/tf holds no transform from '{self.pair[0]}' to '{self.pair[1]}' (it holds: {seen}); "
                    "give --tf PARENT CHILD from these"
                )
            raise BadInput(f"{self.name} holds no messages")
        return t, v


def _positions_only(t: np.ndarray, x: np.ndarray, y: np.ndarray, placed: np.ndarray) -> PoseSeries:
    """A pose topic whose orientation is all zeros (UWB, a total station): positions without a heading."""
    status = np.where(placed, "ok", "missing").astype("<U8")
    nan = np.full(t.size, np.nan)
    return PoseSeries(t, np.where(placed, x, nan), np.where(placed, y, nan), nan, status)


def planar_poses(
    t: np.ndarray, values: np.ndarray, name: str, up: str | None = None
) -> tuple[PoseSeries, LevelledPoses | None]:
    """x, y and heading of each sample in the floor plane fitted to the stream (floor_frame.level).

    Samples with a non-finite number or a zero quaternion are `missing`; wild frames off the
    plane and frames whose tilt is off the body's are `rejected`. A stream whose orientation is
    never set (all-zero quaternions) is positions without a heading, taken as given (None: nothing
    was levelled, there is no body to level by).
    """
    placed = np.all(np.isfinite(values[:, :2]), axis=1)
    norm = np.linalg.norm(values[:, 3:], axis=1)
    if placed.any() and not np.any(norm[placed] > 1e-9):
        return _positions_only(t, values[:, 0], values[:, 1], placed), None
    seconds = (t - t[0]) / NS if t.size else np.zeros(0)
    levelled = level(seconds, values[:, :3], values[:, 3:], up, name=name)
    finite = np.all(np.isfinite(values), axis=1) & (norm > 1e-9)
    status = np.where(levelled.ok, "ok", np.where(finite, "rejected", "missing")).astype("<U8")
    return PoseSeries(t, levelled.x, levelled.y, levelled.theta, status), levelled
