"""`labtool tui [--demo]`: the Textual app (what `labtool` alone opens), or the demo headless.

`make demo` calls `labtool tui --demo`: on a terminal that opens the app on the
simulated robot and camera; from a script, a pipe or CI (no terminal to draw
on) it runs the same simulated experiment headless, as `labtool run` would,
and prints the result table. Textual is imported only when the app opens.
"""

from __future__ import annotations

import argparse
import sys
from datetime import UTC, datetime
from pathlib import Path

from labtool.capture.recording import DEFAULT_ROOT
from labtool.commands.path_options import add_profile_option, profile_from
from labtool.errors import BadInput
from labtool.planning.choice import DEMO_PLAN
from labtool.session.format import make_session_id

# The demo experiment (labtool.planning.choice.DEMO_PLAN) on the simulated lab, as `labtool run` options.
DEMO_RUN = (
    *("--robot", "mock", "--camera", "sim", "--fast", "--image-size", "640x480"),
    *("--path", DEMO_PLAN.kind, "--duration", f"{DEMO_PLAN.duration:g}"),
    *("--validation", f"{DEMO_PLAN.validation:g}", "--seed", str(DEMO_PLAN.seed)),
)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "tui",
        help="the interactive app (also what 'labtool' alone opens); --demo on the simulated lab",
        description="Open the Textual app: setup, camera calibration, path, run, results, sessions. "
        "With --demo it starts on the simulated robot and camera; without a terminal, --demo runs the "
        "same simulated experiment headless and prints the results.",
    )
    p.add_argument("--demo", action="store_true", help="start on the simulated robot and camera")
    p.add_argument(
        "--sessions", type=Path, default=DEFAULT_ROOT, help="folder of sessions (default ./sessions)"
    )
    add_profile_option(p)
    p.set_defaults(func=run)


def has_terminal() -> bool:
    return sys.stdin.isatty() and sys.stdout.isatty()


def open_app(*, demo: bool, sessions_root: Path = DEFAULT_ROOT, profile: str = "khepera2") -> int:
    if not has_terminal():
        raise BadInput(
            "the interactive app needs a terminal; run 'labtool --help' for the headless commands "
            "(or 'labtool tui --demo' for the headless demo)"
        )
    from labtool.kinematics.profiles import load_profile
    from labtool.tui.app import run_app

    return run_app(demo=demo, sessions_root=sessions_root, profile=load_profile(profile))


def run(args: argparse.Namespace) -> int:
    if args.demo and not has_terminal():
        from labtool.commands import run as run_command

        print("labtool: no terminal: running the simulated demo experiment headless", file=sys.stderr)
        parser = argparse.ArgumentParser(prog="labtool")
        run_command.register(parser.add_subparsers())
        argv = ["run", *DEMO_RUN, "--profile", args.profile, "--out", str(_demo_folder(args.sessions))]
        demo_args = parser.parse_args(argv)
        return int(demo_args.func(demo_args) or 0)
    profile_from(args)  # a profile that cannot be read: one sentence, before the terminal is taken
    return open_app(demo=args.demo, sessions_root=args.sessions, profile=args.profile)


def _demo_folder(root: Path) -> Path:
    return root / make_session_id(datetime.now(UTC), "demo")
