"""Helpers for the tests of session folders from someone else: a base session, the commands, the checks.

`make_base(folder)` writes a small simulated session with everything a folder may hold (a
validation phase, commands, events, camera.json, results.json). `run_cli` runs one `labtool`
command in-process with a watchdog, so that a read that blocks fails the test instead of
hanging it. `Outcome.check` is what every command must do on any folder: exit 0, 2 or 5, no
traceback, one sentence on stderr, nothing a terminal would act on. `snapshot` is a folder's
every file (type, bytes, link target), to prove that nothing was written.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import io
import json
import os
import re
import signal
import stat
from dataclasses import dataclass
from pathlib import Path

from labtool import cli
from labtool.capture.rig import camera_model_of, sim_pinhole
from labtool.simulation.sessions import SimulationConfig, simulate_session

# Session and camera of the base: 10 s of identification, 5 s of validation.
BASE_CONFIG = {"duration": 10.0, "validation": 5.0, "seed": 2}
EXPORT_FORMATS = ("ros-yaml", "mat", "csv", "report")
# What a terminal would act on: every control character but the line feed that ends a line.
_CONTROL = re.compile("[\x00-\x09\x0b-\x1f\x7f-\x9f\u202a-\u202e\u2066-\u2069\ud800-\udfff]")


class CommandHung(BaseException):
    """A command ran past its watchdog (a BaseException, so that no `except Exception` swallows it)."""


def make_base(folder: Path) -> Path:
    simulate_session(folder, SimulationConfig(**BASE_CONFIG))
    camera = camera_model_of(sim_pinhole((640, 480)), 0.03).to_dict()
    (folder / "camera.json").write_text(json.dumps(camera, indent=2) + "\n")
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        assert cli.main(["estimate", str(folder)]) == 0
    return folder


@dataclass
class Outcome:
    args: list[str]
    code: int
    out: str
    err: str

    def check(self) -> None:
        """What every command must do with any folder, however it is damaged."""
        where = f"labtool {' '.join(self.args)} -> {self.code}\n{self.err}"
        assert self.code in (0, 2, 5), where
        assert "Traceback" not in self.err, where
        assert not _CONTROL.search(self.out) and not _CONTROL.search(self.err), where
        if self.code != 0:
            last = self.err.rstrip("\n").split("\n")[-1]
            assert last.startswith("labtool: ") and len(last) < 2000, where


def run_cli(args: list[str], timeout: float = 20.0) -> Outcome:
    """`labtool ARGS` in this process, its stdout and stderr captured; `CommandHung` after `timeout` s."""

    def hung(signum: int, frame: object) -> None:
        raise CommandHung(f"labtool {' '.join(args)} ran for more than {timeout} s")

    out, err = io.StringIO(), io.StringIO()
    previous = signal.signal(signal.SIGALRM, hung)
    signal.setitimer(signal.ITIMER_REAL, timeout)
    building = cli.build_parser
    cli.build_parser = _parser  # the same parser every time: building it costs 10 ms a command
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = cli.main(args)
    finally:
        cli.build_parser = building
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
    return Outcome(args, code, out.getvalue(), err.getvalue())


_parser = functools.cache(cli.build_parser)


def snapshot(root: Path, *, skip: tuple[Path, ...] = ()) -> dict[str, tuple]:
    """Every entry under `root` (not following links): its type, and its bytes' hash or its target."""
    out: dict[str, tuple] = {}
    skipped = {str(p) for p in skip}
    for folder, dirs, files in os.walk(root):
        dirs[:] = [d for d in dirs if os.path.join(folder, d) not in skipped]
        for name in dirs + files:
            path = os.path.join(folder, name)
            info = os.lstat(path)
            key = os.path.relpath(path, root)
            if stat.S_ISLNK(info.st_mode):
                out[key] = ("link", os.readlink(path))
            elif stat.S_ISREG(info.st_mode):
                with open(path, "rb") as fh:
                    out[key] = ("file", hashlib.sha256(fh.read()).hexdigest())
            else:
                out[key] = ("other", stat.S_IFMT(info.st_mode))
    return out
