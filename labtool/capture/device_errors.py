"""The one place where robot-link failures from `drivers` become labtool failures (exit 3).

Drivers cannot import labtool, so they raise `drivers.robot.RobotLinkError`
subclasses whose message is already written for the operator. Commands that
talk to a robot wrap that work in `robot_failures()`; the CLI then prints the
message on one line and exits with `RobotFailure.exit_code`.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from drivers.robot import RobotLinkError
from labtool.errors import RobotFailure


def to_robot_failure(exc: RobotLinkError) -> RobotFailure:
    return RobotFailure(str(exc))


@contextmanager
def robot_failures() -> Iterator[None]:
    """Re-raise any `RobotLinkError` inside the block as `RobotFailure`."""
    try:
        yield
    except RobotLinkError as exc:
        raise to_robot_failure(exc) from exc
