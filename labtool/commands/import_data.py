"""`labtool import rosbag|csv ... --out DIR`: a session from another tool's recording.

docs/ros.md describes `import rosbag`, docs/import.md `import csv`.

The Python module cannot be called `import`; it registers the `import` subcommand, whose
sub-subcommands name the foreign format (`rosbag`, `csv`). The reading lives in
`labtool.importers`; this is the command line: options to a selection, the robot
description, and the summary.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from labtool.errors import BadInput
from labtool.importers.csv_columns import parse_spec
from labtool.importers.csv_import import (
    IMU_ROLES,
    IMU_YAW_ROLES,
    POSE_ROLES,
    WHEEL_ROLES,
    CsvSelection,
    import_csv,
)
from labtool.importers.recording import ImportResult, PhaseRequest, RobotDescription
from labtool.importers.ros_controller import read_controller_yaml
from labtool.importers.rosbag import (
    BagSelection,
    JointWheels,
    PoseTopic,
    SpeedWheels,
    TfPair,
    TickWheels,
    import_rosbag,
    list_bag,
)
from labtool.importers.wheel_speeds import SPEED_UNITS
from labtool.kinematics.params import Params
from labtool.kinematics.profiles import load_profile
from labtool.session.distances import parse_distance
from labtool.session.pose_source import OPTIONS as POSE_SOURCE_OPTIONS


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "import",
        help="make a session from another tool's recording (a ROS bag, CSV files, a Motive export)",
        description="Make a session folder from another tool's recording, so that every other command "
        "works on it.",
    )
    formats = p.add_subparsers(dest="format", metavar="FORMAT", required=True)
    r = formats.add_parser(
        "rosbag",
        help="a ROS 1 (.bag) or ROS 2 (sqlite3 .db3, MCAP) bag",
        description="Import wheel angles or encoder ticks and a ground-truth pose from a ROS bag. "
        "`--list` shows the topics and which option takes each. See docs/ros.md.",
    )
    r.add_argument("bag", type=Path, help="a ROS 1 .bag file, or a ROS 2 bag folder (or its .db3 / .mcap)")
    r.add_argument("--list", action="store_true", help="print the bag's topics, types, counts and options")
    r.add_argument("--out", type=Path, help="session folder to create")
    w = r.add_argument_group("wheels (one of)")
    w.add_argument(
        "--joints",
        metavar="TOPIC",
        help="sensor_msgs/JointState topic (positions in radians, or velocities in rad/s without positions)",
    )
    w.add_argument(
        "--left-joint", metavar="NAME[,NAME]", help="the left wheel's joint name; several: their mean"
    )
    w.add_argument("--right-joint", metavar="NAME[,NAME]", help="the right wheel's joint name(s)")
    w.add_argument("--ticks", metavar="TOPIC", help="a topic carrying integer encoder counts")
    w.add_argument(
        "--speeds",
        metavar="TOPIC",
        nargs="?",
        const="",
        help="a topic carrying wheel speeds (or none: each --left/--right-field as TOPIC:FIELD)",
    )
    w.add_argument(
        "--left-field",
        metavar="F[,F]",
        help="the left wheel's count or speed, e.g. data[0], left.ticks, /motor1:rpm; several: their mean; "
        "-F (written --left-field=-F) for a wheel that runs backwards",
    )
    w.add_argument("--right-field", metavar="F[,F]", help="the right wheel's count or speed, e.g. data[1]")
    w.add_argument(
        "--speed-unit",
        choices=tuple(SPEED_UNITS),
        default="rad/s",
        help="the unit of --speeds (default rad/s)",
    )
    w.add_argument(
        "--speed-mean-before",
        action="store_true",
        help="each speed is the mean over the period before its stamp (a controller that differences its "
        "counts): integrated by the rectangle rule, not the trapezoid",
    )
    w.add_argument(
        "--gear-ratio",
        type=float,
        default=1.0,
        metavar="G",
        help="motor turns per wheel turn, where the joint or speed is the motor's (default 1)",
    )
    w.add_argument(
        "--ticks-per-rev",
        type=int,
        metavar="N",
        help="encoder counts per wheel revolution (--ticks: required without --profile; --joints: the "
        "encoder behind the angles, when known)",
    )
    g = r.add_argument_group("ground truth (one of)")
    g.add_argument(
        "--pose",
        metavar="TOPIC",
        help="PoseStamped, PoseWithCovarianceStamped, TransformStamped or nav_msgs/Odometry topic",
    )
    g.add_argument("--tf", nargs=2, metavar=("PARENT", "CHILD"), help="one transform on /tf")
    g.add_argument(
        "--up",
        choices=("x", "y", "z"),
        help="the pose frame's height axis (default: found from the data; the floor is fitted either way)",
    )
    o = r.add_argument_group("onboard reference, instead of or beside a ground truth (docs/onboard.md)")
    o.add_argument("--imu", metavar="TOPIC", help="sensor_msgs/Imu topic: the gyro's z rate (and yaw)")
    distance_and_pose_source(r, o)
    r.add_argument(
        "--stamps",
        choices=("header", "receive"),
        default="header",
        help="message header stamps (default) or the bag's receive times",
    )
    phase_and_robot_options(r)
    r.add_argument("--json", action="store_true", help="print the listing or the summary as JSON")
    r.set_defaults(func=run)
    _register_csv(formats)


def distance_and_pose_source(p: argparse.ArgumentParser, onboard: argparse._ArgumentGroup) -> None:
    """The options both importers share about the reference: tape-measured runs, the pose source."""
    onboard.add_argument(
        "--distance",
        action="append",
        default=[],
        metavar="T0,T1,METRES[,STD]",
        help="a tape-measured straight run between two rests (session seconds from the first message "
        "imported; STD default 0.001 m); repeatable",
    )
    p.add_argument(
        "--pose-source",
        choices=POSE_SOURCE_OPTIONS,
        default="camera",
        help="what made the poses, recorded in the session: camera (default), motion-capture, "
        "scan-matcher or visual-odometry (a lidar's or a camera's odometry: its error drifts, and the "
        "estimate models it so), positioning (UWB, a total station: positions without a heading)",
    )


def phase_and_robot_options(p: argparse.ArgumentParser) -> None:
    """The options every importer shares: how to cut the phases, and the robot (docs/cli.md)."""
    ph = p.add_mutually_exclusive_group()
    ph.add_argument(
        "--validation-last", type=float, metavar="S", help="the last S seconds are the validation"
    )
    ph.add_argument("--split", type=float, metavar="T", help="validation from T session seconds on")
    p.add_argument(
        "--trajectory-at-rest",
        action="store_true",
        help="an endpoint session: one trajectory phase per motion between two rests",
    )
    rb = p.add_mutually_exclusive_group()
    rb.add_argument(
        "--profile", metavar="NAME|FILE", help="a robot profile (e.g. khepera2) or its .toml file"
    )
    rb.add_argument(
        "--nominal",
        type=Params.parse,
        metavar="R_RIGHT,R_LEFT,WHEELBASE",
        help="the controller's configured wheel radii and wheelbase in metres",
    )
    rb.add_argument("--from-yaml", type=Path, metavar="FILE", help="a diff_drive_controller parameter file")


def _register_csv(formats: argparse._SubParsersAction) -> None:
    c = formats.add_parser(
        "csv",
        help="wheels and poses from CSV, tab- or space-separated text, tagged logs or a Motive export",
        description="Import wheel counts and a ground-truth pose (or positions, or the robot's gyro) from "
        "text files: a CSV with or without a header, tab- or space-separated columns, lines that begin "
        "with a record tag, or an OptiTrack Motive export. See docs/import.md.",
    )
    c.add_argument("--out", type=Path, help="session folder to create")
    c.add_argument(
        "--wheels",
        required=True,
        metavar="FILE[@TAG]:TIME,LEFT,RIGHT",
        help="the wheels' file and columns (header names or 0-based indices; LEFT as a+b: the mean of two "
        "wheels; @TAG: only lines whose first cell is TAG)",
    )
    c.add_argument(
        "--poses",
        metavar="FILE[@TAG]:TIME,X,Y[,YAW] | TAKE.csv",
        help="the poses' file and columns (without YAW: positions only), or a Motive export (with "
        "--rigid-body); leave it out where the gyro (--imu) is the reference",
    )
    c.add_argument("--rigid-body", metavar="NAME", help="the robot's rigid body in a Motive export")
    c.add_argument(
        "--up",
        choices=("x", "y", "z"),
        help="a Motive frame's height axis (default: found from the data)",
    )
    c.add_argument(
        "--increments", action="store_true", help="the wheel columns hold counts since the previous row"
    )
    c.add_argument(
        "--time-unit", default="s", metavar="s|ms|us|ns", help="unit of the time columns (default s)"
    )
    c.add_argument("--length-unit", default="m", metavar="m|cm|mm", help="unit of X and Y (default m)")
    c.add_argument("--yaw-unit", default="rad", metavar="rad|deg", help="unit of YAW (default rad)")
    c.add_argument(
        "--wheel-unit",
        default="ticks",
        metavar="ticks|rad|deg|rev",
        help="the wheel columns: encoder counts (default) or wheel angles",
    )
    c.add_argument(
        "--pose-offset",
        type=float,
        default=0.0,
        metavar="S",
        help="seconds added to the pose times to put them on the wheels' clock (default 0)",
    )
    c.add_argument(
        "--ticks-per-rev",
        type=int,
        metavar="N",
        help="encoder counts per wheel revolution (required for counts without --profile)",
    )
    o = c.add_argument_group("onboard reference, instead of or beside the poses (docs/onboard.md)")
    gyro = o.add_mutually_exclusive_group()
    gyro.add_argument(
        "--imu",
        metavar="FILE[@TAG]:TIME,YAW_RATE[,YAW]",
        help="the robot's gyro: its yaw rate about the floor's up axis (counter-clockwise positive) and "
        "the IMU's own yaw, if logged",
    )
    gyro.add_argument(
        "--imu-yaw",
        metavar="FILE[@TAG]:TIME,YAW",
        help="an IMU log with a yaw and no rate: the rate is the yaw's central difference",
    )
    o.add_argument(
        "--imu-unit",
        default="rad",
        metavar="rad|deg",
        help="the gyro's angle unit: YAW_RATE in it per second, YAW in it (default rad)",
    )
    distance_and_pose_source(c, o)
    phase_and_robot_options(c)
    c.add_argument("--json", action="store_true", help="print the summary as JSON")
    c.set_defaults(func=run_csv)


def _selection(args: argparse.Namespace) -> BagSelection:
    given = [bool(args.joints), bool(args.ticks), args.speeds is not None]
    if sum(given) != 1:
        raise BadInput(
            "give the wheels with one of --joints TOPIC, --ticks TOPIC or --speeds [TOPIC] (see --list)"
        )
    wheels: JointWheels | TickWheels | SpeedWheels
    if args.joints:
        if not (args.left_joint and args.right_joint):
            raise BadInput(
                "--joints needs --left-joint NAME and --right-joint NAME (--list shows the joints)"
            )
        wheels = JointWheels(args.joints, args.left_joint, args.right_joint)
    elif args.ticks:
        if not (args.left_field and args.right_field):
            raise BadInput(
                "--ticks needs --left-field F and --right-field F (--list shows the integer fields)"
            )
        wheels = TickWheels(args.ticks, args.left_field, args.right_field, args.ticks_per_rev)
    else:
        if not (args.left_field and args.right_field):
            raise BadInput(
                "--speeds needs --left-field F and --right-field F, each F a field of the --speeds topic or "
                "TOPIC:FIELD"
            )
        wheels = SpeedWheels(
            args.speeds or None, args.left_field, args.right_field, args.speed_unit, args.speed_mean_before
        )
    if (args.pose and args.tf) or not (args.pose or args.tf or args.imu):
        raise BadInput(
            "give the ground truth with one of --pose TOPIC or --tf PARENT CHILD, or the robot's gyro with "
            "--imu TOPIC (see --list)"
        )
    truth = PoseTopic(args.pose) if args.pose else TfPair(*args.tf) if args.tf else None
    return BagSelection(
        wheels, truth, args.stamps, args.up, args.gear_ratio, pose_source=args.pose_source, imu=args.imu
    )


def _robot(args: argparse.Namespace) -> RobotDescription:
    if args.ticks_per_rev is not None and args.ticks_per_rev <= 0:
        raise BadInput("--ticks-per-rev must be a positive whole number of counts per revolution")
    if args.profile:
        profile = load_profile(args.profile)
        return RobotDescription(
            profile.model,
            profile.nominal,
            args.ticks_per_rev or profile.ticks_per_rev,
            f"profile {args.profile}",
        )
    if args.nominal is not None:
        return RobotDescription("unknown", args.nominal, args.ticks_per_rev, "--nominal")
    if args.from_yaml is not None:
        nominal, info = read_controller_yaml(args.from_yaml)
        return RobotDescription(
            "diff_drive_controller",
            nominal,
            args.ticks_per_rev,
            f"{args.from_yaml.name} ({info['controller']})",
            {"diff_drive_controller": info},
        )
    raise BadInput(
        "give the robot: --profile NAME|FILE, --nominal R_RIGHT,R_LEFT,WHEELBASE or "
        "--from-yaml controller.yaml"
    )


def run(args: argparse.Namespace) -> int:
    if args.list:
        listing = list_bag(args.bag)
        if args.json:
            print(json.dumps(listing, indent=2))
        else:
            sys.stdout.write(listing_text(listing))
        return 0
    if args.out is None:
        raise BadInput("give the session folder to create with --out DIR (or --list to see the bag)")
    selection = _selection(args)
    robot = _robot(args)
    started = time.perf_counter()
    distances = tuple(parse_distance(text) for text in args.distance)
    result = import_rosbag(args.bag, args.out, selection, robot, _phases(args), distances)
    return _report(args, str(args.bag), result, time.perf_counter() - started)


def _phases(args: argparse.Namespace) -> PhaseRequest:
    return PhaseRequest(args.validation_last, args.split, args.trajectory_at_rest)


def _report(args: argparse.Namespace, what: str, result: ImportResult, elapsed: float) -> int:
    """The folder on stdout and a one-line summary on stderr, or the summary as JSON."""
    if args.json:
        print(json.dumps(summary(result), indent=2))
    else:
        print(
            f"imported {what}: {result.encoder_rows} wheel readings, {result.poses_ok} poses"
            + (f" (+{result.poses_other} missing or rejected)" if result.poses_other else "")
            + f", {result.span[1] - result.span[0]:.1f} s in {elapsed:.1f} s; phases: "
            + ", ".join(f"{p.name} {p.t0:.1f}-{p.t1:.1f} s" for p in result.phases),
            file=sys.stderr,
        )
        print(result.folder)
    return 0


def run_csv(args: argparse.Namespace) -> int:
    if args.out is None:
        raise BadInput("give the session folder to create with --out DIR")
    if args.poses is None and args.imu is None and args.imu_yaw is None:
        raise BadInput(
            "give the reference: --poses FILE:TIME,X,Y[,YAW] (or a Motive export), or the robot's gyro "
            "with --imu FILE:TIME,YAW_RATE[,YAW] or --imu-yaw FILE:TIME,YAW (docs/import.md)"
        )
    imu = None
    if args.imu is not None:
        imu = parse_spec(args.imu, "--imu", IMU_ROLES, optional=1)
    elif args.imu_yaw is not None:
        imu = parse_spec(args.imu_yaw, "--imu-yaw", IMU_YAW_ROLES)
    selection = CsvSelection(
        wheels=parse_spec(args.wheels, "--wheels", WHEEL_ROLES, several=("LEFT", "RIGHT")),
        poses=None if args.poses is None else parse_spec(args.poses, "--poses", POSE_ROLES, optional=1),
        rigid_body=args.rigid_body,
        increments=args.increments,
        time_unit=args.time_unit,
        length_unit=args.length_unit,
        yaw_unit=args.yaw_unit,
        wheel_unit=args.wheel_unit,
        pose_offset=args.pose_offset,
        up=args.up,
        imu=imu,
        imu_yaw_only=args.imu_yaw is not None,
        imu_unit=args.imu_unit,
    )
    robot = _robot(args)
    started = time.perf_counter()
    distances = tuple(parse_distance(text) for text in args.distance)
    result = import_csv(selection, args.out, robot, _phases(args), args.pose_source, distances)
    files = sorted({str(spec.path) for spec in selection.specs()})
    return _report(args, " + ".join(files), result, time.perf_counter() - started)


def summary(result: ImportResult) -> dict[str, Any]:
    return {
        "session": str(result.folder),
        "encoder_rows": result.encoder_rows,
        "poses_ok": result.poses_ok,
        "poses_missing_or_rejected": result.poses_other,
        "ticks_per_rev": result.ticks_per_rev,
        "overlap": list(result.span),
        "phases": [{"name": p.name, "t0": p.t0, "t1": p.t1} for p in result.phases],
    }


def listing_text(listing: dict[str, Any]) -> str:
    """The --list table: topic, type, count, the option that takes it, and what it offers."""
    start = datetime.fromtimestamp(listing["start_ns"] / 1e9, UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    lines = [f"{listing['bag']} ({listing['format']}): {listing['duration']:.1f} s from {start}"]
    rows = [("topic", "type", "count", "option", "")] + [
        (t["topic"], t["msgtype"], str(t["count"]), t["option"] or "-", t["detail"])
        for t in listing["topics"]
    ]
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    for r in rows:
        cells = [r[0].ljust(widths[0]), r[1].ljust(widths[1]), r[2].rjust(widths[2]), r[3].ljust(widths[3])]
        lines.append("  ".join([*cells, r[4]]).rstrip())
    if not listing["topics"]:
        lines.append("(no topics)")
    return "\n".join(lines) + "\n"
