"""`labtool` in a real terminal (tmux), driven by key presses and read back with capture-pane.

The same path an operator takes over SSH: the installed `labtool` command,
a pseudo-terminal, keys with their real escape sequences. Killing the tmux
session hangs up the terminal (SIGHUP), which is what a dropped SSH
connection does: the robot must be stopped and the session finalised.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from labtool.session.reader import load

TMUX = shutil.which("tmux")
LABTOOL = Path(sys.executable).with_name("labtool")
pytestmark = pytest.mark.skipif(TMUX is None, reason="tmux is not installed")


class Terminal:
    """One tmux session on a tmux server of its own (no other tmux user is touched)."""

    def __init__(self, name: str) -> None:
        self.name = name

    def tmux(self, *args: str, **kwargs: object) -> subprocess.CompletedProcess:
        # pytest exports COLUMNS/LINES; a terminal program must measure its real terminal instead.
        env = {k: v for k, v in os.environ.items() if k not in ("COLUMNS", "LINES", "TMUX")}
        return subprocess.run([TMUX, "-L", self.name, *args], env=env, **kwargs)  # type: ignore[call-overload]

    def keys(self, *keys: str, pause: float = 0.05) -> None:
        """Press keys one after the other, at a person's pace.

        After Tab a person looks where the focus went; keys sent within a few
        tens of milliseconds can still reach the field left behind. After
        Escape tmux itself waits (escape-time) before it knows that no Alt
        combination is coming.
        """
        for key in keys:
            self.tmux("send-keys", "-t", self.name, key, check=True)
            time.sleep(0.3 if key in ("Tab", "Escape") else pause)

    def text(self) -> str:
        out = self.tmux("capture-pane", "-p", "-t", self.name, capture_output=True, text=True)
        return out.stdout

    def wait_for(self, what: str | Callable[[str], bool], timeout: float = 20.0) -> str:
        deadline = time.monotonic() + timeout
        text = ""
        while time.monotonic() < deadline:
            text = self.text()
            if (what in text) if isinstance(what, str) else what(text):
                return text
            time.sleep(0.1)
        raise AssertionError(f"the terminal never showed {what!r}; it shows:\n{text}")

    def running(self) -> bool:
        """Whether labtool still runs in the pane (the pane is kept after it exits, to show why)."""
        out = self.tmux(
            "display-message", "-p", "-t", self.name, "#{pane_dead}", capture_output=True, text=True
        )
        return out.returncode == 0 and out.stdout.strip() == "0"

    def hang_up(self) -> None:
        """Close the terminal under the program, as a dropped SSH connection does (SIGHUP)."""
        self.tmux("kill-session", "-t", self.name, capture_output=True)

    def kill(self) -> None:
        self.tmux("kill-server", capture_output=True)


@pytest.fixture
def terminal(tmp_path: Path) -> Iterator[Callable[..., Terminal]]:
    started: list[Terminal] = []

    def start(*args: str, size: tuple[int, int] = (100, 30)) -> Terminal:
        term = Terminal(f"labtool-test-{uuid.uuid4().hex[:8]}")
        command = " ".join([str(LABTOOL), *args])
        term.tmux(
            "new-session",
            "-d",
            "-s",
            term.name,
            "-x",
            str(size[0]),
            "-y",
            str(size[1]),
            command,
            ";",
            "set-option",
            "-t",
            term.name,
            "remain-on-exit",
            "on",
            check=True,
            cwd=tmp_path,
        )
        started.append(term)
        return term

    try:
        yield start
    finally:
        for term in started:
            term.kill()


def _session_time(text: str) -> float:
    """The session time the Run step's status line shows (-1 before it shows one)."""
    found = re.search(r"\| identification \d+% t (\d+\.\d) s", text.replace("\n", " "))
    return float(found.group(1)) if found else -1.0


def _short_path(term: Terminal, duration: str, validation: str) -> None:
    """On the Path step: Tab from the path kind to the duration fields and type over them."""
    term.keys("3")
    term.wait_for("predicted σ")  # planned: the screen is up
    time.sleep(0.5)  # a person reads the screen before typing
    term.keys("Tab", "Tab", "C-u", *duration, "Tab", "C-u", *validation, "Escape")
    term.wait_for(f"in {duration} s")


@pytest.mark.timeout(120)
def test_an_operator_runs_an_experiment_in_a_terminal(terminal, tmp_path):
    term = terminal()  # plain `labtool`, in tmp_path: sessions go to ./sessions
    term.wait_for("1 Setup")
    term.keys("c")
    term.wait_for("connected: firmware K-Team Khepera II")
    _short_path(term, "15", "10")
    term.keys("4")
    term.wait_for("idle: press s")
    term.keys("s")
    term.wait_for("marker ok")
    text = term.wait_for("ml *", timeout=90)  # the run ends by itself and the app shows the Results step
    assert "validation position error" in text and "true (sim)" in text
    folders = list((tmp_path / "sessions").iterdir())
    assert len(folders) == 1
    data = load(folders[0])
    assert data.status == "complete" and data.phase_names == ("identification", "validation")
    results = json.loads((folders[0] / "results.json").read_text())
    shown = next(line for line in text.splitlines() if "ml *" in line)
    assert f"{results['methods']['ml']['r_right'] * 1000:.4f}" in shown
    term.keys("q")
    deadline = time.monotonic() + 10
    while term.running() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not term.running()
    assert "Traceback" not in term.text()


@pytest.mark.timeout(90)
def test_a_dropped_connection_stops_the_robot_and_finalises_the_session(terminal, tmp_path):
    root = tmp_path / "sessions"
    term = terminal("tui", "--sessions", str(root))
    term.wait_for("1 Setup")
    _short_path(term, "300", "0")
    term.keys("4", "s")
    term.wait_for("identification", timeout=20)
    term.wait_for(lambda text: _session_time(text) >= 3.0, timeout=20)
    (folder,) = list(root.iterdir())
    assert _processes_mentioning(str(root))  # the app, seen from outside
    term.hang_up()
    deadline = time.monotonic() + 30
    manifest: dict = {}
    while time.monotonic() < deadline:
        manifest = json.loads((folder / "session.json").read_text())
        if manifest["status"] != "recording":
            break
        time.sleep(0.2)
    assert manifest["status"] == "aborted", manifest
    assert manifest["reason"] == "stopped by SIGHUP"
    data = load(folder)
    assert any(e["kind"] == "robot_stop" for e in data.events)
    assert (data.commands.left[-1], data.commands.right[-1]) == (0, 0)
    assert data.phase("identification").duration < 60
    # ... and the app has ended by itself: no process left behind, asleep without its terminal.
    deadline = time.monotonic() + 10
    while _processes_mentioning(str(root)) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _processes_mentioning(str(root))


def _processes_mentioning(text: str) -> list[int]:
    """Live (not zombie) processes whose command line contains `text`."""
    found = []
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            cmdline = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = (proc / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if text in cmdline and state != "Z" and int(proc.name) != os.getpid():
            found.append(int(proc.name))
    return found
