"""Typed failures a user can cause, each carrying a sentence that says what to do.

The CLI turns any `LabtoolError` into one line on stderr and its `exit_code`
(the codes are fixed by docs/cli.md), so expected failures never show a
traceback.

Drivers cannot import labtool: they raise their own exceptions
(`drivers.robot.RobotLinkError`, `drivers.camera.CameraError`) with a message
already written for the operator. `device_error` / `device_errors` below are
the one place that turns them into `RobotFailure` (exit 3) and `CameraFailure`
(exit 4), for the capture engine, the rig, re-tracking, the app and the
commands alike. It lives here because every labtool package may import this
module, `vision` included, which must not import `capture`.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from contextlib import contextmanager


class LabtoolError(Exception):
    """Base of every expected failure; the message is written for the operator."""

    exit_code = 2


class CheckFailed(LabtoolError):
    """A result did not meet a check the user asked for."""

    exit_code = 1


class BadInput(LabtoolError):
    """Bad arguments or an unreadable input file."""

    exit_code = 2


class SessionError(BadInput):
    """A session folder that does not follow docs/session-format.md."""


class WriteFailed(LabtoolError):
    """A file could not be written (disk full, no permission, folder gone); nothing else was touched."""

    exit_code = 2


class SessionWriteError(WriteFailed):
    """Recording could not continue (disk full, folder removed); the data already written is kept."""


class RobotFailure(LabtoolError):
    """The robot did not answer or answered wrongly."""

    exit_code = 3


class CameraFailure(LabtoolError):
    """The camera or the tracker failed."""

    exit_code = 4


class NotIdentifiable(LabtoolError):
    """The data cannot identify the parameters; the message names the motion that is missing."""

    exit_code = 5


class Interrupted(LabtoolError):
    """The operator stopped the run (Ctrl-C, SIGHUP, the app's stop key)."""

    exit_code = 130


class Terminated(Interrupted):
    """SIGTERM (a service manager, `kill`): 128 + 15, as a shell reports a process it terminated."""

    exit_code = 143


# --------------------------------------------------------------------------- driver failures


def device_error(exc: BaseException) -> LabtoolError | None:
    """The labtool failure for a driver's exception, or None when `exc` is not a device failure.

    A `LabtoolError` is returned as it is, so that a caller may map whatever it caught.
    """
    if isinstance(exc, LabtoolError):
        return exc
    from drivers.robot import RobotLinkError  # typing only: cheap

    if isinstance(exc, RobotLinkError):
        return RobotFailure(str(exc))
    # drivers.camera imports OpenCV: look it up only if something imported it already (no
    # CameraError can exist otherwise), so that a robot-only command never pays for OpenCV.
    camera = sys.modules.get("drivers.camera")
    if camera is not None and isinstance(exc, camera.CameraError):
        return CameraFailure(str(exc))
    return None


def camera_failure(exc: BaseException) -> LabtoolError:
    """Whatever a camera driver raised while delivering frames, as the operator's sentence.

    A camera read runs third-party code (OpenCV, a V4L2 driver); any exception there means
    the camera failed, so even an unknown one becomes a `CameraFailure` naming its type.
    """
    mapped = device_error(exc)
    if mapped is not None:
        return mapped
    return CameraFailure(
        str(exc) or f"the camera failed ({exc.__class__.__name__}); check its cable and driver"
    )


@contextmanager
def device_errors() -> Iterator[None]:
    """Re-raise a driver's `RobotLinkError` or `CameraError` inside the block as its labtool failure."""
    try:
        yield
    except Exception as exc:
        mapped = device_error(exc)
        if mapped is None or mapped is exc:
            raise
        raise mapped from exc
