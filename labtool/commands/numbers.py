"""Numeric options, checked where they are parsed: one sentence naming the option, its unit and range.

argparse's own `type=float` lets through what no command can use -- `nan`, `inf`, a negative
slip, a seed numpy refuses, a baud rate the robot does not speak -- and each then ended in a
traceback far from the option. These argparse types raise `BadInput` instead (argparse does
not catch it), so `labtool` prints the sentence and exits 2, as for every bad argument.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from labtool.errors import BadInput
from labtool.kinematics.params import Params
from labtool.kinematics.profiles import RobotProfile, load_profile
from protocols.khepera import BAUD_RATES

MAX_SEED = 2**63 - 1  # what numpy's generators accept, and more than any user types
MAX_IMAGE_SIDE = 8192  # pixels: a camera mode, not a memory exhaustion


def number(
    option: str,
    *,
    unit: str = "",
    minimum: float | None = None,
    maximum: float | None = None,
    above: float | None = None,
    example: str = "",
) -> Callable[[str], float]:
    """An argparse type: a finite float in [minimum, maximum] (and > `above`), else one sentence."""
    if minimum is not None and maximum is not None:
        wanted = f"from {minimum:g} to {maximum:g}"
    elif above is not None and maximum is not None:
        wanted = f"above {above:g} and at most {maximum:g}"
    elif minimum is not None:
        wanted = f"of at least {minimum:g}"
    elif above is not None:
        wanted = f"above {above:g}"
    else:
        wanted = f"of at most {maximum:g}" if maximum is not None else ""
    suffix = f" {unit}" if unit else ""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        ok = math.isfinite(value)
        ok = ok and (minimum is None or value >= minimum) and (maximum is None or value <= maximum)
        ok = ok and (above is None or value > above)
        if not ok:
            where = f"a number {wanted}{suffix}" if wanted else f"a number{suffix}"
            raise BadInput(f"{option} {text}: give {where}" + (f", e.g. {example}" if example else ""))
        return value

    return parse


def whole(
    option: str, *, minimum: int = 0, maximum: int = MAX_SEED, what: str = "a whole number"
) -> Callable[[str], int]:
    """An argparse type: an integer in [minimum, maximum], else one sentence."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or not minimum <= value <= maximum:
            top = "" if maximum >= MAX_SEED else f" to {maximum}"
            raise BadInput(f"{option} {text}: give {what} from {minimum}{top}")
        return value

    return parse


seed = whole("--seed", what="a seed, a whole number")


def baud(text: str) -> int:
    """--baud: one of the rates the Khepera II's mode switch selects."""
    rates = ", ".join(map(str, BAUD_RATES))
    try:
        value = int(text)
    except ValueError:
        value = None
    if value not in BAUD_RATES:
        raise BadInput(f"--baud {text}: the Khepera II runs at one of {rates} (its mode switch says which)")
    return value  # type: ignore[return-value]


def image_size(text: str, option: str = "--image-size") -> tuple[int, int]:
    """WIDTHxHEIGHT of a simulated camera, at least 160x120 and at most MAX_IMAGE_SIDE a side."""
    try:
        w, h = (int(v) for v in text.lower().replace("×", "x").split("x"))
    except ValueError:
        raise BadInput(f"{option} '{text}' is not WIDTHxHEIGHT, e.g. 1024x768") from None
    if w < 160 or h < 120 or max(w, h) > MAX_IMAGE_SIDE:
        raise BadInput(f"{option} {text}: give at least 160x120 and at most {MAX_IMAGE_SIDE} pixels a side")
    return w, h


def true_params(text: str, profile: RobotProfile | None = None) -> Params:
    """--true of the simulated robot (the Khepera II, or `profile`): near its nominal values, in metres
    or with a unit."""
    profile = profile or load_profile("khepera2")
    return Params.parse(text).near(profile.nominal, given=text, what="--true", robot=profile.name)
