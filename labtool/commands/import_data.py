"""`labtool import rosbag BAG --out DIR ...`: a session from another tool's recording (docs/ros.md).

The Python module cannot be called `import`; it registers the `import` subcommand, whose
sub-subcommands name the foreign format (`rosbag` today). The reading lives in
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
from labtool.importers.recording import ImportResult, PhaseRequest, RobotDescription
from labtool.importers.ros_controller import read_controller_yaml
from labtool.importers.rosbag import (
    BagSelection,
    JointWheels,
    PoseTopic,
    TfPair,
    TickWheels,
    import_rosbag,
    list_bag,
)
from labtool.kinematics.params import Params
from labtool.kinematics.profiles import load_profile
from labtool.session.distances import parse_distance


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "import",
        help="make a session from another tool's recording (a ROS bag)",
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
    w.add_argument("--joints", metavar="TOPIC", help="sensor_msgs/JointState topic (positions in radians)")
    w.add_argument("--left-joint", metavar="NAME", help="the left wheel's joint name")
    w.add_argument("--right-joint", metavar="NAME", help="the right wheel's joint name")
    w.add_argument("--ticks", metavar="TOPIC", help="a topic carrying integer encoder counts")
    w.add_argument("--left-field", metavar="F", help="the left wheel's count, e.g. data[0] or left.ticks")
    w.add_argument("--right-field", metavar="F", help="the right wheel's count, e.g. data[1]")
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
    o = r.add_argument_group("onboard reference, instead of or beside a ground truth (docs/onboard.md)")
    o.add_argument("--imu", metavar="TOPIC", help="sensor_msgs/Imu topic: the gyro's z rate (and yaw)")
    o.add_argument(
        "--distance",
        action="append",
        default=[],
        metavar="T0,T1,METRES[,STD]",
        help="a tape-measured straight run between two rests (session seconds from the first message "
        "imported; STD default 0.001 m); repeatable",
    )
    r.add_argument(
        "--stamps",
        choices=("header", "receive"),
        default="header",
        help="message header stamps (default) or the bag's receive times",
    )
    ph = r.add_mutually_exclusive_group()
    ph.add_argument(
        "--validation-last", type=float, metavar="S", help="the last S seconds are the validation"
    )
    ph.add_argument("--split", type=float, metavar="T", help="validation from T session seconds on")
    r.add_argument(
        "--trajectory-at-rest",
        action="store_true",
        help="an endpoint session: one trajectory phase per motion between two rests",
    )
    rb = r.add_mutually_exclusive_group()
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
    r.add_argument("--json", action="store_true", help="print the listing or the summary as JSON")
    r.set_defaults(func=run)


def _selection(args: argparse.Namespace) -> BagSelection:
    if bool(args.joints) == bool(args.ticks):
        raise BadInput("give the wheels with one of --joints TOPIC or --ticks TOPIC (see --list)")
    if args.joints:
        if not (args.left_joint and args.right_joint):
            raise BadInput(
                "--joints needs --left-joint NAME and --right-joint NAME (--list shows the joints)"
            )
        wheels: JointWheels | TickWheels = JointWheels(args.joints, args.left_joint, args.right_joint)
    else:
        if not (args.left_field and args.right_field):
            raise BadInput(
                "--ticks needs --left-field F and --right-field F (--list shows the integer fields)"
            )
        wheels = TickWheels(args.ticks, args.left_field, args.right_field, args.ticks_per_rev)
    if (args.pose and args.tf) or not (args.pose or args.tf or args.imu):
        raise BadInput(
            "give the ground truth with one of --pose TOPIC or --tf PARENT CHILD, or the robot's gyro with "
            "--imu TOPIC (see --list)"
        )
    truth = PoseTopic(args.pose) if args.pose else TfPair(*args.tf) if args.tf else None
    return BagSelection(wheels, truth, args.stamps, imu=args.imu)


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
    request = PhaseRequest(args.validation_last, args.split, args.trajectory_at_rest)
    distances = tuple(parse_distance(text) for text in args.distance)
    started = time.perf_counter()
    result = import_rosbag(args.bag, args.out, selection, robot, request, distances)
    elapsed = time.perf_counter() - started
    if args.json:
        print(json.dumps(summary(result), indent=2))
    else:
        print(
            f"imported {args.bag}: {result.encoder_rows} wheel readings, {result.poses_ok} poses"
            + (f" (+{result.poses_other} missing or rejected)" if result.poses_other else "")
            + f", {result.span[1] - result.span[0]:.1f} s in {elapsed:.1f} s; phases: "
            + ", ".join(f"{p.name} {p.t0:.1f}-{p.t1:.1f} s" for p in result.phases),
            file=sys.stderr,
        )
        print(result.folder)
    return 0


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
