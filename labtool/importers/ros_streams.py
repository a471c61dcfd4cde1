"""The streams a calibration reads from ROS messages: the wheels and the ground truth.

Each stream collects the raw messages of its topic while the bag is read, then decodes them:
in bulk, at byte offsets proven on a reference message (`ros_wire`), for every message laid
out as one of a few references, and one message at a time for the rest (a JointState of
another publisher, a /tf message of another layout). Both paths give the same rows:
a stamp in integer nanoseconds and the stream's numbers. What a stream cannot find (a joint, a
field, a transform) is a `BadInput` naming it and listing what the topic does hold.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from labtool.errors import BadInput
from labtool.importers import ros_wire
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

MAX_TILT = math.radians(5.0)  # roll or pitch beyond this: the pose is not in a z-up floor frame
MAX_TILTED_FRACTION = 0.01  # a few tilted samples (a glitch) are rejected; more refuse the stream
MAX_LAYOUTS = 4  # references tried for the bulk path before the rest is decoded one by one
REFERENCE_SEARCH = 200  # messages looked at to find a reference
INTEGER_KINDS = frozenset({"int8", "int16", "int32", "int64", "uint8", "uint16", "uint32", "uint64", "byte"})


def pose_paths(msgtype: str) -> list[str]:
    """x, y and the quaternion of a pose type, as field paths."""
    base = POSE_FIELDS[msgtype]
    pos, rot = (
        ("translation", "rotation") if msgtype.endswith("TransformStamped") else ("position", "orientation")
    )
    return [f"{base}.{pos}.x", f"{base}.{pos}.y", *(f"{base}.{rot}.{c}" for c in "xyzw")]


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
    """The two wheels' positions (rad) of sensor_msgs/JointState messages that name both joints."""

    width = 2

    def __init__(self, topic: str, left: str, right: str, stamps: str) -> None:
        super().__init__(topic, stamps)
        self.left, self.right = left, right
        self.joints_seen: set[str] = set()

    def _index(self, msg: Any) -> tuple[int, int] | None:
        names = list(msg.name)
        self.joints_seen.update(names)
        if self.left not in names or self.right not in names or len(msg.position) != len(names):
            return None
        return names.index(self.left), names.index(self.right)

    def fields(self, msg: Any, msgtype: str) -> list[str] | None:
        idx = self._index(msg)
        return None if idx is None else self._stamped([f"position[{idx[0]}]", f"position[{idx[1]}]"])

    def values(self, msg: Any, msgtype: str, receive_ns: int) -> tuple[int, list[float]] | None:
        idx = self._index(msg)
        if idx is None:
            return None
        return self.stamp(msg, receive_ns), [float(msg.position[idx[0]]), float(msg.position[idx[1]])]

    def result(self, typestore: Any, ros1: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t, v = self.rows(typestore, ros1)
        if not t.size:
            missing = [j for j in (self.left, self.right) if j not in self.joints_seen]
            if missing:
                raise BadInput(
                    f"{self.name} has no joint '{missing[0]}' (its joints: "
                    f"{', '.join(sorted(self.joints_seen)) or 'none'}); give --left-joint and --right-joint "
                    "from these"
                )
            raise BadInput(
                f"{self.name} carries no positions for joints '{self.left}' and '{self.right}' (only names, "
                "or velocities); labtool needs the wheel angles"
            )
        good = np.all(np.isfinite(v), axis=1)
        return t[good], v[good, 0], v[good, 1]


def integer_fields(fielddefs: dict[str, Any], msgtype: str, prefix: str = "", depth: int = 0) -> list[str]:
    """The integer fields of a type, as --left-field/--right-field would name them ('data[i]')."""
    out: list[str] = []
    if depth > 4 or msgtype not in fielddefs:
        return out
    for name, (node, detail) in fielddefs[msgtype][1]:
        path = f"{prefix}{name}"
        kind = int(node)
        if kind == 1 and detail[0] in INTEGER_KINDS:
            out.append(path)
        elif kind == 2 and detail not in ("std_msgs/msg/Header", "std_msgs/msg/MultiArrayLayout"):
            out.extend(integer_fields(fielddefs, detail, path + ".", depth + 1))
        elif kind in (3, 4):
            sub_kind, sub = detail[0]
            if int(sub_kind) == 1 and sub[0] in INTEGER_KINDS:
                out.append(f"{path}[i]")
            elif int(sub_kind) == 2:
                out.extend(integer_fields(fielddefs, sub, f"{path}[i].", depth + 1))
    return out


class TickStream(Stream):
    """Two integer fields (encoder counts) of every message of a topic."""

    width = 2

    def __init__(
        self, topic: str, fields: tuple[str, str], stamps: str, msgtype: str, fielddefs: dict
    ) -> None:
        super().__init__(topic, stamps)
        self.paths = fields
        self.msgtype = msgtype
        self.known = integer_fields(fielddefs, msgtype)
        self.steps = []
        for f in fields:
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
                raise BadInput(f"{topic} field {f} is a {kind}, not a number; it needs encoder counts")
            self.steps.append(steps)

    def _no_field(self, f: str) -> BadInput:
        return BadInput(
            f"{self.name} ({self.msgtype}) has no field {f} (its integer fields: "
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

    def result(self, typestore: Any, ros1: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t, v = self.rows(typestore, ros1)
        if not t.size:
            raise BadInput(f"{self.name} holds no messages")
        for f, col in zip(self.paths, v.T, strict=True):
            bad = ~np.isfinite(col) | (col != np.round(col))
            if bad.any():
                raise BadInput(
                    f"{self.name} field {f} holds {col[np.argmax(bad)]!r}, not an integer count; --ticks "
                    "takes encoder counts (use --joints for wheel angles in radians)"
                )
        return t, v[:, 0].astype(np.int64), v[:, 1].astype(np.int64)


class PoseStream(Stream):
    """x, y and the quaternion of a pose topic, or of one parent -> child transform on /tf."""

    width = 6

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
        return self.stamp(tr, receive_ns), [p.x, p.y, q.x, q.y, q.z, q.w]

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


def _positions_only(
    t: np.ndarray, x: np.ndarray, y: np.ndarray, placed: np.ndarray
) -> tuple[PoseSeries, dict[str, int]]:
    """A pose topic whose orientation is all zeros (UWB, a total station): positions without a heading."""
    status = np.where(placed, "ok", "missing").astype("<U8")
    nan = np.full(t.size, np.nan)
    series = PoseSeries(t, np.where(placed, x, nan), np.where(placed, y, nan), nan, status)
    counts = {"poses_tilted_rejected": 0, "poses_invalid": int(t.size - placed.sum())}
    return series, {**counts, "poses_without_heading": int(placed.sum())}


def planar_poses(t: np.ndarray, values: np.ndarray, name: str) -> tuple[PoseSeries, dict[str, int]]:
    """x, y and yaw of each sample; a stream tilted beyond MAX_TILT is refused (the floor is z up)."""
    x, y, qx, qy, qz, qw = values.T
    norm = np.sqrt(qx**2 + qy**2 + qz**2 + qw**2)
    finite = np.all(np.isfinite(values), axis=1) & (norm > 1e-9)
    placed = np.isfinite(x) & np.isfinite(y)
    if placed.any() and not np.any(norm[placed] > 1e-9):  # no orientation ever set: positions only
        return _positions_only(t, x, y, placed)
    with np.errstate(invalid="ignore", divide="ignore"):
        qx, qy, qz, qw = (c / norm for c in (qx, qy, qz, qw))
        yaw = np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy**2 + qz**2))
        # The angle between the body's z axis and the floor's: roll and pitch together.
        tilt = np.arccos(np.clip(1.0 - 2.0 * (qx**2 + qy**2), -1.0, 1.0))
    tilted = finite & (tilt > MAX_TILT)
    n_ok = int(np.count_nonzero(finite))
    if n_ok and np.count_nonzero(tilted) > MAX_TILTED_FRACTION * n_ok:
        share = 100.0 * np.count_nonzero(tilted) / n_ok
        median = math.degrees(float(np.median(tilt[finite])))
        raise BadInput(
            f"{name}: {share:.0f} % of the poses have a roll or pitch above {math.degrees(MAX_TILT):.0f}° "
            f"(median tilt {median:.1f}°): labtool needs the floor plane with z up, so give poses in a "
            "z-up frame (a motion-capture system set to y-up gives this)"
        )
    status = np.where(finite, np.where(tilted, "rejected", "ok"), "missing").astype("<U8")
    ok = status == "ok"
    nan = np.full(t.size, np.nan)
    series = PoseSeries(t, np.where(ok, x, nan), np.where(ok, y, nan), np.where(ok, yaw, nan), status)
    return series, {"poses_tilted_rejected": int(np.count_nonzero(tilted)), "poses_invalid": t.size - n_ok}
