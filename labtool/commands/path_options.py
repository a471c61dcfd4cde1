"""The path and robot options of `labtool run`, `labtool plan` and `labtool simulate`, declared once.

The path options, their help and defaults come from `labtool.planning.choice`
(`PathPlan`, `PATH_NUMBERS`), the same description the app's Path form is
built from, so the same words give the same path in every front end. The robot
options are `--profile NAME|FILE` (docs/profiles.md) and `--marker
SEP,FORWARD,LEFT[,YAW_DEG]` (the marker as mounted; `run` and `replay --retrack`
tell the tracker, `simulate` moves the true one), or `--tag DICT:ID:SIZE[,...]` for a printed tag,
with `--marker-height`, wherever a tracker is told the marker.
"""

from __future__ import annotations

import argparse
from dataclasses import fields

from labtool.commands import numbers
from labtool.errors import BadInput
from labtool.kinematics.marker import MarkerMount
from labtool.kinematics.profiles import RobotProfile, load_profile, shipped_profiles
from labtool.planning.choice import DIRECTION_WORDS, PATH_NUMBERS, PathPlan
from labtool.planning.paths import PATH_KINDS, SQUARE_DIRECTIONS

_DEFAULT = PathPlan()


def add_path_options(
    parser: argparse.ArgumentParser, *, validation: bool = True, every_kind: bool = False
) -> None:
    """--path, --validation-path, --duration, --validation, --speed, --radius, --side, --bound,
    --direction and --seed, in a group of their own.

    validation: declare --validation-path and --validation (`labtool plan` predicts the
    identification alone). every_kind: without --path, the command looks at every kind.
    """
    group = parser.add_argument_group("path")
    if every_kind:
        group.add_argument("--path", choices=PATH_KINDS, help="only this path (default: compare every kind)")
    else:
        group.add_argument(
            "--path",
            default=_DEFAULT.kind,
            choices=PATH_KINDS,
            help=f"identification path (default {_DEFAULT.kind})",
        )
    if validation:
        group.add_argument(
            "--validation-path",
            choices=PATH_KINDS,
            help="validation path (default: another kind than --path)",
        )
    for number in PATH_NUMBERS:
        if number.name == "validation" and not validation:
            continue
        default = getattr(_DEFAULT, number.name)
        group.add_argument(
            f"--{number.name}",
            type=float,
            default=default,
            metavar=number.unit.upper(),
            help=number.describe(default),
        )
    words = ", ".join(f"{d}: {DIRECTION_WORDS[d]}" for d in SQUARE_DIRECTIONS)
    group.add_argument(
        "--direction",
        default=_DEFAULT.direction,
        choices=SQUARE_DIRECTIONS,
        help=f"which way circle, figure8 and square go round ({words}; default {_DEFAULT.direction})",
    )
    group.add_argument(
        "--seed",
        type=int,
        default=_DEFAULT.seed,
        help=f"seed of the generic path (and of a simulated robot and camera; default {_DEFAULT.seed})",
    )


def path_plan_from(args: argparse.Namespace, kind: str | None = None) -> PathPlan:
    """The PathPlan the options ask for (`kind` instead of --path, for a command that compares kinds).

    Checked: a number below its least value or an unknown kind is BadInput (exit 2).
    """
    given = {f.name: getattr(args, f.name) for f in fields(PathPlan) if hasattr(args, f.name)}
    given["kind"] = kind or args.path or _DEFAULT.kind
    given["validation_kind"] = getattr(args, "validation_path", None)
    plan = PathPlan(**given)
    plan.check()
    return plan


def add_profile_option(parser: argparse.ArgumentParser) -> None:
    """--profile NAME|FILE: a shipped robot profile or a user's TOML (docs/profiles.md)."""
    parser.add_argument(
        "--profile",
        default="khepera2",
        metavar="NAME|FILE",
        help=f"robot profile: {', '.join(shipped_profiles())}, or a .toml file (docs/profiles.md; "
        "default khepera2)",
    )


def add_marker_option(parser: argparse.ArgumentParser, help_text: str, *, tag: bool = False) -> None:
    """`--marker`; with `tag`, also `--tag` and `--marker-height` (a marker is LEDs or a tag: one of
    the two, into the same `args.marker`)."""
    metavar = "SEP,FORWARD,LEFT[,YAW_DEG]"
    if not tag:
        parser.add_argument("--marker", type=marker_option, metavar=metavar, help=help_text)
        return
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--marker", type=marker_option, metavar=metavar, help=help_text)
    group.add_argument(
        "--tag",
        dest="marker",
        type=tag_option,
        metavar="DICT:ID:SIZE[,FORWARD,LEFT[,YAW_DEG]]",
        help="a printed tag as the marker instead of LEDs: OpenCV's dictionary (DICT_4X4_50, "
        "DICT_APRILTAG_36h11, ...), the id, the black square's side in metres, and optionally its "
        "centre's offset from the axle midpoint (metres) and its yaw (degrees); docs/camera.md",
    )
    parser.add_argument(
        "--marker-height",
        type=numbers.number("--marker-height", unit="m", minimum=0.0, maximum=0.999, example="0.035"),
        metavar="METRES",
        help="the marker's height above the floor, the plane it is tracked on (default: the calibration's)",
    )


def marker_option(text: str) -> MarkerMount:
    """`--marker`'s value: the LED separation, the LED midpoint's offset from the axle midpoint
    (forward, left; metres) and the marker's yaw (degrees)."""
    try:
        return MarkerMount.parse(text)
    except BadInput as exc:
        raise BadInput(f"--marker: {exc}") from None


def tag_option(text: str) -> MarkerMount:
    """`--tag`'s value: DICT:ID:SIZE, then optionally the tag centre's offset and its yaw."""
    try:
        return MarkerMount.parse_tag(text)
    except BadInput as exc:
        raise BadInput(f"--tag: {exc}") from None


def profile_from(args: argparse.Namespace) -> RobotProfile:
    return load_profile(getattr(args, "profile", None) or "khepera2")
