"""ROS bags written with rosbags' own writers from sessions whose truth is known (tests and bench/).

`session_to_bag` publishes what a ROS robot would have recorded during a simulated session: the
wheel angles as sensor_msgs/JointState (the counts times 2 pi / ticks per revolution, as a
driver on a 600-count encoder publishes them) or as raw ticks, and the camera's poses as one of
the pose types (or as a /tf transform), stamped at the session's times from `BASE_NS`. The
reader never sees labtool's own files, so the importer is checked against a bag that only
rosbags wrote.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from labtool.session.reader import load

NS = 1_000_000_000
BASE_NS = 1_700_000_000 * NS  # 2023-11-14T22:13:20Z: the clock of the recorded robot
LEFT, RIGHT = "left_wheel_joint", "right_wheel_joint"
TICKS_TYPE = "labtool_test/msg/WheelTicks"
TICKS_DEF = "std_msgs/Header header\nint32 left_ticks\nint32 right_ticks\n"
TF_DEF = "geometry_msgs/TransformStamped[] transforms\n"
STORAGES = ("ros1", "sqlite3", "mcap")
POSE_KINDS = {
    "pose": "geometry_msgs/msg/PoseStamped",
    "pose_cov": "geometry_msgs/msg/PoseWithCovarianceStamped",
    "transform": "geometry_msgs/msg/TransformStamped",
    "odometry": "nav_msgs/msg/Odometry",
    "tf": "tf2_msgs/msg/TFMessage",
}


def bag_path(folder: Path, storage: str, name: str = "run") -> Path:
    return folder / (f"{name}.bag" if storage == "ros1" else name)


class BagWriter:
    """One bag of any storage, with the serializer and message classes of its ROS version."""

    def __init__(self, path: Path, storage: str) -> None:
        self.ros1 = storage == "ros1"
        self.store = get_typestore(Stores.ROS1_NOETIC if self.ros1 else Stores.LATEST)
        extra = get_types_from_msg(TICKS_DEF, TICKS_TYPE)
        if "tf2_msgs/msg/TFMessage" not in self.store.types:
            extra.update(get_types_from_msg(TF_DEF, "tf2_msgs/msg/TFMessage"))
        self.store.register(extra)
        if self.ros1:
            self.writer: Any = Writer1(path)
        else:
            plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
            self.writer = Writer2(path, version=9, storage_plugin=plugin)
        self.serialize = self.store.serialize_ros1 if self.ros1 else self.store.serialize_cdr
        self.connections: dict[str, Any] = {}

    def __enter__(self) -> BagWriter:
        self.writer.open()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.writer.close()

    def t(self, name: str) -> Any:
        return self.store.types[name]

    def write(self, topic: str, msg: Any, receive_ns: int) -> None:
        msgtype = msg.__msgtype__
        if topic not in self.connections:
            self.connections[topic] = self.writer.add_connection(topic, msgtype, typestore=self.store)
        self.writer.write(self.connections[topic], int(receive_ns), self.serialize(msg, msgtype))

    # -- message builders
    def stamp(self, ns: int) -> Any:
        return self.t("builtin_interfaces/msg/Time")(sec=int(ns // NS), nanosec=int(ns % NS))

    def header(self, ns: int, frame: str = "") -> Any:
        h = self.t("std_msgs/msg/Header")
        if self.ros1:
            return h(seq=0, stamp=self.stamp(ns), frame_id=frame)
        return h(stamp=self.stamp(ns), frame_id=frame)

    def joint_state(self, ns: int, names: list[str], positions: list[float]) -> Any:
        empty = np.zeros(0)
        return self.t("sensor_msgs/msg/JointState")(
            header=self.header(ns), name=names, position=np.array(positions), velocity=empty, effort=empty
        )

    def ticks(self, ns: int, left: int, right: int) -> Any:
        return self.t(TICKS_TYPE)(header=self.header(ns), left_ticks=int(left), right_ticks=int(right))

    def int32_array(self, values: list[int]) -> Any:
        layout = self.t("std_msgs/msg/MultiArrayLayout")(dim=[], data_offset=0)
        return self.t("std_msgs/msg/Int32MultiArray")(layout=layout, data=np.array(values, dtype=np.int32))

    def pose(
        self, kind: str, ns: int, x: float, y: float, q: tuple[float, float, float, float], z: float = 0.02
    ) -> Any:
        point = self.t("geometry_msgs/msg/Point")(x=x, y=y, z=z)
        quat = self.t("geometry_msgs/msg/Quaternion")(x=q[0], y=q[1], z=q[2], w=q[3])
        pose = self.t("geometry_msgs/msg/Pose")(position=point, orientation=quat)
        if kind == "pose":
            return self.t("geometry_msgs/msg/PoseStamped")(header=self.header(ns, "world"), pose=pose)
        cov = np.zeros(36)
        if kind == "pose_cov":
            with_cov = self.t("geometry_msgs/msg/PoseWithCovariance")(pose=pose, covariance=cov)
            return self.t("geometry_msgs/msg/PoseWithCovarianceStamped")(
                header=self.header(ns, "world"), pose=with_cov
            )
        if kind == "odometry":
            with_cov = self.t("geometry_msgs/msg/PoseWithCovariance")(pose=pose, covariance=cov)
            vec = self.t("geometry_msgs/msg/Vector3")
            twist = self.t("geometry_msgs/msg/Twist")(
                linear=vec(x=0.0, y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=0.0)
            )
            twist_cov = self.t("geometry_msgs/msg/TwistWithCovariance")(twist=twist, covariance=cov)
            return self.t("nav_msgs/msg/Odometry")(
                header=self.header(ns, "world"), child_frame_id="base_link", pose=with_cov, twist=twist_cov
            )
        return self.transform(ns, "world", "base_link", x, y, q)

    def transform(self, ns: int, parent: str, child: str, x: float, y: float, q: tuple[float, ...]) -> Any:
        vec = self.t("geometry_msgs/msg/Vector3")(x=x, y=y, z=0.02)
        rot = self.t("geometry_msgs/msg/Quaternion")(x=q[0], y=q[1], z=q[2], w=q[3])
        tr = self.t("geometry_msgs/msg/Transform")(translation=vec, rotation=rot)
        return self.t("geometry_msgs/msg/TransformStamped")(
            header=self.header(ns, parent), child_frame_id=child, transform=tr
        )

    def tf(self, transforms: list[Any]) -> Any:
        return self.t("tf2_msgs/msg/TFMessage")(transforms=transforms)

    def imu(self, ns: int, rate: float) -> Any:
        """A sensor_msgs/Imu with the yaw rate `rate` (rad/s) and no orientation, as a ROBOTIS driver
        publishes it (orientation_covariance[0] = -1, REP 145)."""
        vec = self.t("geometry_msgs/msg/Vector3")
        quat = self.t("geometry_msgs/msg/Quaternion")(x=0.0, y=0.0, z=0.0, w=1.0)
        no_orientation = np.zeros(9)
        no_orientation[0] = -1.0
        return self.t("sensor_msgs/msg/Imu")(
            header=self.header(ns, "imu_link"),
            orientation=quat,
            orientation_covariance=no_orientation,
            angular_velocity=vec(x=0.001, y=-0.002, z=rate),
            angular_velocity_covariance=np.zeros(9),
            linear_acceleration=vec(x=0.0, y=0.0, z=9.81),
            linear_acceleration_covariance=np.zeros(9),
        )


def yaw_quaternion(theta: float, tilt: float = 0.0) -> tuple[float, float, float, float]:
    """The quaternion of heading theta about z, then `tilt` rad of roll about the body's x."""
    cz, sz = math.cos(theta / 2), math.sin(theta / 2)
    cx, sx = math.cos(tilt / 2), math.sin(tilt / 2)
    # q = qz(theta) * qx(tilt)
    return (cz * sx, sz * sx, sz * cx, cz * cx)


def session_to_bag(
    session: Path,
    bag: Path,
    storage: str = "mcap",
    *,
    wheels: str = "joints",
    truth: str = "pose",
    receive_delay_ns: int = 3_000_000,
    receive_jitter_ns: int = 0,
    pose_offset_ns: int = 0,
    tilt: float = 0.0,
    zero_stamps: bool = False,
    extra_joints: bool = False,
    seed: int = 0,
) -> Path:
    """Write the session's encoders and ok poses as a bag; returns the bag's path.

    wheels: "joints" (JointState on /joint_states), "ticks" (WheelTicks on /wheel_ticks) or
    "int32" (Int32MultiArray [left, right] on /wheel_ticks, no header). truth: a key of
    POSE_KINDS, on /mocap/pose (or /tf for "tf"). Receive times are the stamps plus
    `receive_delay_ns` (plus uniform jitter up to `receive_jitter_ns`).
    """
    data = load(session)
    rng = np.random.default_rng(seed)
    k = 2.0 * math.pi / data.ticks_per_rev
    enc, poses = data.encoders, data.poses
    events: list[tuple[int, int, int]] = [(BASE_NS + round(float(t) * NS), 0, i) for i, t in enumerate(enc.t)]
    ok = np.flatnonzero(poses.is_ok)
    events += [(BASE_NS + round(float(poses.t[i]) * NS) + pose_offset_ns, 1, int(i)) for i in ok]
    events.sort()
    with BagWriter(bag, storage) as w:
        for ns, what, i in events:
            receive = (
                ns + receive_delay_ns + (int(rng.integers(0, receive_jitter_ns)) if receive_jitter_ns else 0)
            )
            stamp = 0 if zero_stamps else ns
            if what == 0:
                left, right = int(enc.left[i]), int(enc.right[i])
                if wheels == "joints":
                    names, pos = [LEFT, RIGHT], [left * k, right * k]
                    if extra_joints:  # an arm's joints in the same message, and the wheels' order swapped
                        names, pos = ["arm_joint", RIGHT, LEFT], [0.1, right * k, left * k]
                    w.write("/joint_states", w.joint_state(stamp, names, pos), receive)
                elif wheels == "ticks":
                    w.write("/wheel_ticks", w.ticks(stamp, left, right), receive)
                else:
                    w.write("/wheel_ticks", w.int32_array([left, right]), receive)
            else:
                q = yaw_quaternion(float(poses.theta[i]), tilt)
                x, y = float(poses.x[i]), float(poses.y[i])
                if truth == "tf":
                    w.write(
                        "/tf",
                        w.tf(
                            [
                                w.transform(stamp, "map", "odom", 0.0, 0.0, (0, 0, 0, 1)),
                                w.transform(stamp, "world", "base_link", x, y, q),
                            ]
                        ),
                        receive,
                    )
                else:
                    w.write("/mocap/pose", w.pose(truth, stamp, x, y, q), receive)
    return bag


# --------------------------------------------------------------------------- a real-world-like bag

MOTOR_TYPE = "labtool_test/msg/MotorRpm"
MOTOR_DEF = "std_msgs/Header header\nfloat64 rpm\n"
FOUR = ("front_left_wheel", "rear_left_wheel", "front_right_wheel", "rear_right_wheel")
MOTORS = tuple(f"/motor/{name}" for name in FOUR)


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton products of quaternions (x, y, z, w), row by row or against one."""
    ax, ay, az, aw = np.moveaxis(np.asarray(a, dtype=float), -1, 0)
    bx, by, bz, bw = np.moveaxis(np.asarray(b, dtype=float), -1, 0)
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


def axis_angle(axis: tuple[float, float, float], angle: np.ndarray | float) -> np.ndarray:
    """Quaternions (x, y, z, w) of rotations by `angle` (rad) about `axis`."""
    u = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    half = 0.5 * np.asarray(angle, dtype=float)[..., None]
    return np.concatenate([np.sin(half) * u, np.cos(half)], axis=-1)


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Vectors v (n, 3) rotated by the quaternion q (4,)."""
    u, w = np.asarray(q[:3]), float(q[3])
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def real_world_bag(
    session: Path,
    bag: Path,
    storage: str = "mcap",
    *,
    wheels: str = "four_joints",
    frame_tilt_deg: float = 3.0,
    y_up: bool = True,
    body_offset_deg: tuple[float, float, float] = (7.0, -6.0, 4.0),
    tilt_noise_deg: float = 0.3,
    height_noise: float = 0.0005,
    gear_ratio: float = 30.0,
    rpm_resolution: float = 1.0,
    resend_share: float = 0.1,
    speed_window: str = "before",
    seed: int = 0,
) -> Path:
    """The session as a real motion-capture lab and a four-wheel base record it.

    The poses: the robot level on a floor that the motion-capture frame sees `frame_tilt_deg`
    off level (its height drifts across the room), in a y-up frame (OptiTrack's default) when
    `y_up`; the rigid body rotated from the robot's axes by `body_offset_deg` (rotations about
    the robot's x, y, z in turn: two tilts and a yaw); each frame with `tilt_noise_deg` of
    orientation noise and `height_noise` m of height noise on top of the session's own; and a
    share `resend_share` of them sent twice with the same stamp (a republishing recorder).

    The wheels, `wheels`: "four_joints" -- a JointState of the four wheels of a skid-steer base
    (FOUR), each pair's wheels off their side's angle by a chain's play in opposite directions,
    so that their mean is the side's angle; or "speeds" -- one topic per motor (MOTORS,
    Header + float64 rpm), the motor's mean speed over the step before each stamp (a controller
    that differences its counts; `speed_window="around"`: over the encoder period around the
    stamp, a speed at the stamp), `gear_ratio` motor turns per wheel turn, rounded to
    `rpm_resolution`, the left motors mounted mirrored (their rpm is negative forward), each
    topic stamped a millisecond after the one before.
    """
    data = load(session)
    rng = np.random.default_rng(seed)
    k = 2.0 * math.pi / data.ticks_per_rev
    enc, poses = data.encoders, data.poses
    # The frame: the floor tilted about a horizontal axis, then (y up) z of the floor -> y of the frame.
    frame = axis_angle((math.cos(0.6), math.sin(0.6), 0.0), math.radians(frame_tilt_deg))
    if y_up:
        frame = quat_mul(axis_angle((1.0, 0.0, 0.0), -0.5 * math.pi), frame)
    rx, ry, rz = (math.radians(a) for a in body_offset_deg)
    body = quat_mul(
        quat_mul(axis_angle((0, 0, 1.0), rz), axis_angle((0, 1.0, 0), ry)), axis_angle((1.0, 0, 0), rx)
    )
    ok = np.flatnonzero(poses.is_ok)
    m = ok.size
    floor = np.column_stack([poses.x[ok], poses.y[ok], np.full(m, 0.12) + rng.normal(0, height_noise, m)])
    position = quat_rotate(frame, floor)
    jitter = rng.normal(0.0, math.radians(tilt_noise_deg), (m, 2))
    wobble = quat_mul(axis_angle((1.0, 0, 0), jitter[:, 0]), axis_angle((0, 1.0, 0), jitter[:, 1]))
    robot = quat_mul(axis_angle((0, 0, 1.0), poses.theta[ok]), wobble)
    orientation = quat_mul(frame, quat_mul(robot, body))
    events: list[tuple[int, int, int]] = [(BASE_NS + round(float(t) * NS), 0, i) for i, t in enumerate(enc.t)]
    events += [(BASE_NS + round(float(poses.t[i]) * NS), 1, j) for j, i in enumerate(ok)]
    events.sort()
    t_enc = enc.t.astype(float)
    angle = {"left": enc.left * k, "right": enc.right * k}
    period = float(np.median(np.diff(t_enc)))
    store_writer = BagWriter(bag, storage)
    store_writer.store.register(get_types_from_msg(MOTOR_DEF, MOTOR_TYPE))
    with store_writer as w:
        for ns, what, i in events:
            if what == 1:
                q = tuple(float(c) for c in orientation[i])
                p = position[i]
                msg = w.pose("pose", ns, float(p[0]), float(p[1]), q, z=float(p[2]))
                w.write("/mocap/pose", msg, ns + 3_000_000)
                if rng.random() < resend_share:
                    w.write("/mocap/pose", msg, ns + 4_000_000)
                continue
            t = t_enc[i]
            if wheels == "four_joints":
                play = 0.02 * math.sin(0.7 * t)
                left, right = angle["left"][i], angle["right"][i]
                pos = [left + play, left - play, right - play, right + play]
                w.write("/wheel_states", w.joint_state(ns, list(FOUR), pos), ns + 2_000_000)
                continue
            for j, (topic, side) in enumerate(zip(MOTORS, ("left", "left", "right", "right"), strict=True)):
                stamp = t + 0.001 * j
                if speed_window == "before":  # the mean over the step since this motor's last stamp
                    span = t - t_enc[i - 1] if i else period
                    a, b = np.interp([stamp - span, stamp], t_enc, angle[side])
                else:  # the speed at the stamp: the mean over the period around it
                    span = period
                    a, b = np.interp([stamp - 0.5 * span, stamp + 0.5 * span], t_enc, angle[side])
                rpm = (b - a) / span * gear_ratio * 60.0 / (2.0 * math.pi)
                rpm = -rpm if side == "left" else rpm
                rpm = round(rpm / rpm_resolution) * rpm_resolution
                header = w.header(BASE_NS + round(stamp * NS))
                w.write(topic, w.t(MOTOR_TYPE)(header=header, rpm=float(rpm)), ns + 2_000_000 + j)
    return bag


def speed_stamps(session: Path, hz: float) -> np.ndarray:
    """The header stamps (ns) of a wheel's speed topic at `hz` over the session's encoder span."""
    t_enc = load(session).encoders.t.astype(float)
    return np.array(
        [BASE_NS + round(float(t) * NS) for t in np.arange(t_enc[0] + 1.0 / hz, t_enc[-1], 1.0 / hz)]
    )


def two_rate_bag(session: Path, bag: Path, left_hz: float = 20.0, right_hz: float = 100.0) -> Path:
    """The session's wheels as two motor-rpm topics at different rates (/motor/left at `left_hz`,
    /motor/right at `right_hz`; Header + float64 rpm, gear 30, whole rpm, each speed the mean over
    the step before its stamp) and its poses on /mocap/pose, level and z-up."""
    data = load(session)
    k = 2.0 * math.pi / data.ticks_per_rev
    t_enc = data.encoders.t.astype(float)
    angle = {"left": data.encoders.left * k, "right": data.encoders.right * k}
    events: list[tuple[int, str]] = [(int(ns), "left") for ns in speed_stamps(session, left_hz)]
    events += [(int(ns), "right") for ns in speed_stamps(session, right_hz)]
    events += [
        (BASE_NS + round(float(data.poses.t[i]) * NS), str(i)) for i in np.flatnonzero(data.poses.is_ok)
    ]
    events.sort()
    step = {"left": 1.0 / left_hz, "right": 1.0 / right_hz}
    writer = BagWriter(bag, "mcap")
    writer.store.register(get_types_from_msg(MOTOR_DEF, MOTOR_TYPE))
    with writer as w:
        for ns, what in events:
            t = (ns - BASE_NS) / NS
            if what not in step:
                i = int(what)
                q = yaw_quaternion(float(data.poses.theta[i]))
                w.write(
                    "/mocap/pose", w.pose("pose", ns, float(data.poses.x[i]), float(data.poses.y[i]), q), ns
                )
                continue
            a, b = np.interp([t - step[what], t], t_enc, angle[what])
            rpm = round((b - a) / step[what] * 30.0 * 60.0 / (2.0 * math.pi))
            w.write(f"/motor/{what}", w.t(MOTOR_TYPE)(header=w.header(ns), rpm=float(rpm)), ns)
    return bag
