"""The `labtool` command: the TUI with no arguments, headless subcommands otherwise.

Each subcommand lives in its own module under `labtool.commands` and exposes
`register(subparsers)`; this file only wires them up and turns expected
failures into one line on stderr and the exit code of docs/cli.md. Nothing
here imports Textual, so every subcommand runs without a terminal.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import signal
import sys
from collections.abc import Sequence
from types import FrameType
from typing import Any, NoReturn

from labtool import __version__
from labtool.errors import BadInput, Interrupted, LabtoolError, Terminated
from labtool.files.text import printable

# labtool's linear algebra is many small problems: a multithreaded BLAS only fights the robot
# loop and other jobs for the cores (measured: a one-hour estimate 2.5-4.7 s with threads, 2.5-3.1 s
# without, on a busy 2-core machine). Set before numpy is first imported; a user's setting wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

# Modules under labtool.commands, in the order `labtool --help` lists them.
COMMAND_MODULES = (
    "simulate",
    "plan",
    "run",
    "sessions",
    "session",
    "estimate",
    "replay",
    "validate",
    "export",
    "import_data",
    "camera",
    "info",
    "mock_robot",
    "ports",
    "tui",
)


class Parser(argparse.ArgumentParser):
    """argparse, with a mistake told in one line: what is wrong, the valid choices, where help is.

    argparse prints the whole usage (19 lines for `labtool run`) before the one useful line; the
    subcommands' parsers are of this class too (`add_subparsers` makes them of the parent's).
    """

    def error(self, message: str) -> NoReturn:
        message = message.replace("(choose from ", "(valid: ")
        command = self.prog.removeprefix("labtool").strip()
        where = f"{command}: " if command else ""
        raise BadInput(f"{where}{message}; '{self.prog} --help' lists the options")


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The whole parser, or with `only` one subcommand's module (so that running it imports no other)."""
    parser = Parser(
        prog="labtool",
        description="Calibrate the odometry (wheel radii, wheelbase) of a differential-drive robot.",
    )
    parser.add_argument("--version", action="version", version=f"labtool {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in (only,) if only else COMMAND_MODULES:
        importlib.import_module(f"labtool.commands.{name}").register(sub)
    return parser


def _command_module(first: str) -> str | None:
    """The module of the subcommand `first` names (`mock-robot` -> mock_robot), or None."""
    module = first.replace("-", "_")
    return module if module in COMMAND_MODULES and module.replace("_", "-") == first else None


def main(argv: Sequence[str] | None = None) -> int:
    args_list = list(sys.argv[1:] if argv is None else argv)
    try:
        if not args_list:
            # Before the parser: building it imports every headless command (OpenCV, SciPy), which
            # would double the wait for the app's first screen.
            return _open_tui()
        # Building every command's parser imports OpenCV, SciPy and the capture engine (0.3 s): a named
        # command needs only its own, which keeps `labtool estimate` on an hour of data under a second.
        previous = _terminate_as_exception()
        try:
            args = build_parser(_command_module(args_list[0])).parse_args(args_list)
            if args.command is None:
                return _open_tui()
            return int(args.func(args) or 0)
        finally:
            with contextlib.suppress(ValueError, TypeError):
                signal.signal(signal.SIGTERM, previous)
    except LabtoolError as exc:
        if isinstance(exc, Interrupted) and argv is None:
            _ignore_further_signals()
        print(f"labtool: {printable(exc)}", file=sys.stderr)  # it may quote a file's content
        return exc.exit_code
    except KeyboardInterrupt:
        if argv is None:
            _ignore_further_signals()
        print("labtool: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0


def _terminate_as_exception() -> Any:
    """SIGTERM ends a headless command like Ctrl-C does -- one line and its exit code (143) -- instead
    of killing it mid-write; `labtool run` and the app install their own handlers on top."""

    def handler(signum: int, frame: FrameType | None) -> None:
        raise Terminated("terminated (SIGTERM)")

    try:
        return signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread (a test calling main() from a worker)
        return signal.getsignal(signal.SIGTERM)


def _ignore_further_signals() -> None:
    """The process's exit code is decided: a second Ctrl-C on the way out must not turn 130 into -2."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(ValueError):
            signal.signal(sig, signal.SIG_IGN)


def _open_tui() -> int:
    """`labtool` alone: the Textual app, imported only now so that no headless command pays for it."""
    from labtool.commands.tui import open_app

    return open_app(demo=False)


if __name__ == "__main__":
    sys.exit(main())
