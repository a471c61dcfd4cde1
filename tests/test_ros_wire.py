"""The bulk path of the ROS importer reads exactly what rosbags' deserializer reads, or leaves the message.

Streams mix layouts (frame ids of two lengths, JointStates of other publishers, joints in
another order), ROS 1 headers count `seq`, some writers pad differently or write big-endian
CDR: every message must come out as the message-by-message path reads it.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from labtool.importers import ros_wire
from labtool.importers.ros_streams import JointStream, PoseStream, pose_paths

ROS2 = get_typestore(Stores.LATEST)
ROS1 = get_typestore(Stores.ROS1_NOETIC)


def _header(store, ns: int, frame: str, ros1: bool):
    stamp = store.types["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
    h = store.types["std_msgs/msg/Header"]
    return h(seq=ns % 1000, stamp=stamp, frame_id=frame) if ros1 else h(stamp=stamp, frame_id=frame)


def _pose(store, ros1: bool, ns: int, frame: str, x: float, theta: float) -> bytes:
    t = store.types
    msg = t["geometry_msgs/msg/PoseStamped"](
        header=_header(store, ns, frame, ros1),
        pose=t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=x, y=-x, z=0.1 * x),
            orientation=t["geometry_msgs/msg/Quaternion"](
                x=0.0, y=0.0, z=math.sin(theta / 2), w=math.cos(theta / 2)
            ),
        ),
    )
    ser = store.serialize_ros1 if ros1 else store.serialize_cdr
    return bytes(ser(msg, msg.__msgtype__))


def _joints(store, ros1: bool, ns: int, names: list[str], positions: list[float]) -> bytes:
    empty = np.zeros(0)
    msg = store.types["sensor_msgs/msg/JointState"](
        header=_header(store, ns, "", ros1),
        name=names,
        position=np.array(positions),
        velocity=empty,
        effort=empty,
    )
    ser = store.serialize_ros1 if ros1 else store.serialize_cdr
    return bytes(ser(msg, msg.__msgtype__))


def _slow(stream, store, ros1: bool) -> tuple[np.ndarray, np.ndarray]:
    """The message-by-message answer: the same stream with the bulk path switched off."""
    stream._bulk = lambda *a, **k: None  # type: ignore[method-assign]
    return stream.rows(store, ros1)


@pytest.mark.parametrize("ros1", [False, True])
def test_poses_of_two_frame_ids_decode_in_bulk_as_one_by_one(ros1):
    store = ROS1 if ros1 else ROS2
    rng = np.random.default_rng(1)
    fast, slow = PoseStream("/p", "header"), PoseStream("/p", "header")
    for i in range(500):
        frame = "world" if i % 3 else "mocap_world_frame"
        raw = _pose(
            store, ros1, 1_700_000_000 * 10**9 + i * 10_000_000 + 17, frame, rng.normal(), rng.uniform(-3, 3)
        )
        for s in (fast, slow):
            s.add(raw, 0, "geometry_msgs/msg/PoseStamped")
    t_fast, v_fast = fast.rows(store, ros1)
    t_slow, v_slow = _slow(slow, store, ros1)
    assert np.array_equal(t_fast, t_slow) and np.array_equal(v_fast, v_slow)
    assert t_fast.size == 500 and t_fast[1] - t_fast[0] == 10_000_000


def test_joint_states_of_many_layouts_and_other_publishers():
    """More name orders than bulk layouts, and an arm's messages without the wheels: all read right."""
    orders = [
        ["l", "r"],
        ["r", "l"],
        ["arm", "l", "r"],
        ["r", "arm", "l"],
        ["l", "x", "r"],
        ["r", "l", "x", "y"],
    ]
    fast, slow = JointStream("/j", ["l", "r"], "receive"), JointStream("/j", ["l", "r"], "receive")
    expect = []
    for i in range(600):
        names = orders[i % len(orders)] if i % 7 else ["arm_only"]
        pos = {n: float(k * 10 + i) for k, n in enumerate(names)}
        raw = _joints(ROS2, False, i, names, [pos[n] for n in names])
        for s in (fast, slow):
            s.add(raw, 1000 + i, "sensor_msgs/msg/JointState")
        if "l" in pos:
            expect.append((1000 + i, pos["l"], pos["r"]))
    t_fast, v_fast = fast.rows(ROS2, False)
    t_slow, v_slow = _slow(slow, ROS2, False)
    assert np.array_equal(t_fast, t_slow) and np.array_equal(v_fast, v_slow)
    assert np.array_equal(np.column_stack([t_fast, v_fast]), np.array(expect))


def test_layouts_are_only_trusted_when_rosbags_writes_the_same_bytes():
    raw = _pose(ROS2, False, 5 * 10**9, "world", 1.0, 0.5)
    wanted = ["header.stamp.sec", "header.stamp.nanosec", *pose_paths("geometry_msgs/msg/PoseStamped")]
    layout = ros_wire.find_layout(ROS2, "geometry_msgs/msg/PoseStamped", False, raw, wanted)
    assert layout is not None and layout.dtypes[0] == "<i4" and layout.dtypes[-1] == "<f8"
    done, cols = ros_wire.decode(layout, [raw])
    assert done.all() and cols[0][0] == 5 and cols[2][0] == 1.0
    # Padding that is not zero (another writer's): no layout is proven, the slow path reads it.
    padded = bytearray(raw)
    pad = 4 + 12 + 6  # encapsulation, stamp, length, 'world\0': then padding to the 8-aligned position
    assert raw[pad : pad + 6] == bytes(6)
    padded[pad] = 0xFF
    assert ROS2.deserialize_cdr(bytes(padded), "geometry_msgs/msg/PoseStamped").pose.position.x == 1.0
    assert ros_wire.find_layout(ROS2, "geometry_msgs/msg/PoseStamped", False, bytes(padded), wanted) is None
    # A message of another layout under a proven one is left for the slow path, not misread.
    other = _pose(ROS2, False, 6 * 10**9, "map", 2.0, 0.5)
    done, _ = ros_wire.decode(layout, [raw, other, raw[:20]])
    assert done.tolist() == [True, False, False]
    # Big-endian CDR has its own byte order: the slow path reads it.
    msg = ROS2.deserialize_cdr(raw, "geometry_msgs/msg/PoseStamped")
    big = bytes(ROS2.serialize_cdr(msg, "geometry_msgs/msg/PoseStamped", little_endian=False))
    assert ros_wire.find_layout(ROS2, "geometry_msgs/msg/PoseStamped", False, big, wanted) is None
    stream = PoseStream("/p", "header")
    stream.add(big, 0, "geometry_msgs/msg/PoseStamped")
    t, v = stream.rows(ROS2, False)
    assert t[0] == 5 * 10**9 and v[0, 0] == 1.0


def test_field_paths():
    assert ros_wire.parse_path("a.b[2].c") == ["a", "b", 2, "c"]
    assert ros_wire.parse_path("data[0]") == ["data", 0]
    for bad in ("a..b", "[0]", "a.b[x]", "1a"):
        with pytest.raises(ValueError):
            ros_wire.parse_path(bad)
    defs = ROS2.fielddefs
    assert ros_wire.base_type(defs, "std_msgs/msg/Int32MultiArray", ["data", 3]) == "int32"
    assert ros_wire.base_type(defs, "sensor_msgs/msg/JointState", ["header", "stamp", "sec"]) == "int32"
    assert ros_wire.base_type(defs, "sensor_msgs/msg/JointState", ["name", 0]) == "string"
    assert ros_wire.base_type(defs, "sensor_msgs/msg/JointState", ["header"]) is None
    assert ros_wire.base_type(defs, "sensor_msgs/msg/JointState", ["nope"]) is None


def test_tf_messages_of_several_publishers():
    """The tracker's transform alone, and inside other publishers' messages at another index: all read."""
    tf_type = "tf2_msgs/msg/TFMessage"
    store = get_typestore(Stores.ROS1_NOETIC)
    store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms\n", tf_type))
    t = store.types

    def tr(ns: int, parent: str, child: str, x: float):
        return t["geometry_msgs/msg/TransformStamped"](
            header=_header(store, ns, parent, True),
            child_frame_id=child,
            transform=t["geometry_msgs/msg/Transform"](
                translation=t["geometry_msgs/msg/Vector3"](x=x, y=2 * x, z=0.0),
                rotation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
            ),
        )

    fast, slow = (
        PoseStream("/tf", "header", ("world", "robot")),
        PoseStream("/tf", "header", ("world", "robot")),
    )
    for i in range(300):
        ns = 10**9 + i * 10**7
        if i % 5 == 0:
            transforms = [tr(ns, "odom", "base_link", 9.0), tr(ns, "/world", "robot", float(i))]
        elif i % 5 == 1:
            transforms = [tr(ns, "base_link", "laser", 1.0)]
        else:
            transforms = [tr(ns, "world", "robot", float(i))]
        raw = bytes(store.serialize_ros1(t[tf_type](transforms=transforms), tf_type))
        for s in (fast, slow):
            s.add(raw, 0, tf_type)
    t_fast, v_fast = fast.rows(store, True)
    t_slow, v_slow = _slow(slow, store, True)
    assert np.array_equal(t_fast, t_slow) and np.array_equal(v_fast, v_slow)
    assert t_fast.size == 240 and np.array_equal(v_fast[:, 1], 2 * v_fast[:, 0])
    assert ("base_link", "laser") in fast.pairs_seen
