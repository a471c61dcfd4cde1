"""Typed failures a user can cause, each carrying a sentence that says what to do.

The CLI turns any `LabtoolError` into one line on stderr and its `exit_code`
(the codes are fixed by docs/cli.md), so expected failures never show a
traceback. Drivers cannot import labtool; their own exceptions are mapped to
these at the edge (see `labtool.cli`).
"""

from __future__ import annotations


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


class SessionWriteError(LabtoolError):
    """Recording could not continue (disk full, folder removed); the data already written is kept."""

    exit_code = 2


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
    """The operator stopped the run (Ctrl-C, SIGTERM, SIGHUP)."""

    exit_code = 130
