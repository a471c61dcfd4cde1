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
import signal
import subprocess
import sys
import time
import uuid
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from labtool.session.reader import load

TMUX = shutil.which("tmux")
LABTOOL = Path(sys.executable).with_name("labtool")
# A developer without tmux skips these; CI has it, so there a missing tmux fails (in the fixture)
# rather than letting the only tests of the real terminal path go unrun unnoticed.
ON_CI = bool(os.environ.get("CI"))
pytestmark = pytest.mark.skipif(TMUX is None and not ON_CI, reason="tmux is not installed")


class Terminal:
    """One tmux session on a tmux server of its own (no other tmux user is touched)."""

    def __init__(self, name: str, state: str) -> None:
        self.name = name
        self.state = state
        self.pane: tuple[int, str] | None = None  # the program's pid and start time, once it runs

    def tmux(self, *args: str, **kwargs: object) -> subprocess.CompletedProcess:
        # pytest exports COLUMNS/LINES; a terminal program must measure its real terminal instead.
        env = {k: v for k, v in os.environ.items() if k not in ("COLUMNS", "LINES", "TMUX")}
        env["XDG_STATE_HOME"] = self.state  # the app's log (labtool/tui/terminal.py), not the user's
        return subprocess.run([TMUX, "-L", self.name, *args], env=env, **kwargs)  # type: ignore[call-overload]

    def keys(self, *keys: str, pause: float = 0.05) -> None:
        """Press keys one after the other, at a person's pace.

        After Tab a person looks where the focus went; keys sent within a few
        tens of milliseconds can still reach the field left behind. After
        Escape tmux itself waits (escape-time) before it knows that no Alt
        combination is coming. After C-u a person sees the field empty: a
        field's key bindings act when the key comes back from the field, so
        digits typed at once after it can land before it clears the field.
        """
        for key in keys:
            self.tmux("send-keys", "-t", self.name, key, check=True)
            time.sleep(0.3 if key in ("Tab", "Escape", "C-u") else pause)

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
        """End the tmux server (a hang-up for the pane) and then the program, if it still runs 5 s later.

        A program that ignores or mishandles SIGHUP would otherwise keep running after the test,
        holding its session folder and a core; the pid is checked with its start time, so that a
        pid the system gave to another process since is never hit.
        """
        self.tmux("kill-server", capture_output=True)
        deadline = time.monotonic() + 5.0
        while self._pane_running() and time.monotonic() < deadline:
            time.sleep(0.1)
        if self._pane_running():
            assert self.pane is not None
            os.kill(self.pane[0], signal.SIGKILL)
            warnings.warn(f"labtool (pid {self.pane[0]}) outlived its terminal by 5 s; killed", stacklevel=1)

    def remember_pane(self) -> None:
        out = self.tmux(
            "display-message", "-p", "-t", self.name, "#{pane_pid}", capture_output=True, text=True
        )
        pid = out.stdout.strip()
        if out.returncode == 0 and pid.isdigit() and (start := _start_time(int(pid))) is not None:
            self.pane = (int(pid), start)

    def _pane_running(self) -> bool:
        return self.pane is not None and _start_time(self.pane[0]) == self.pane[1]


def _start_time(pid: int) -> str | None:
    """When the process started (clock ticks since boot), or None when it no longer runs."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return None if fields[0] == "Z" else fields[19]  # state, ..., starttime (field 22 of stat)


@pytest.fixture
def terminal(tmp_path: Path) -> Iterator[Callable[..., Terminal]]:
    if TMUX is None:
        pytest.fail("tmux is not installed, and CI is set: CI must run the terminal tests")
    started: list[Terminal] = []

    def start(*args: str, size: tuple[int, int] = (100, 30)) -> Terminal:
        term = Terminal(f"labtool-test-{uuid.uuid4().hex[:8]}", str(tmp_path / "state"))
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
        term.remember_pane()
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
    """On the Path step: Tab from the path kind to the duration fields and type over them.

    As a person does, each field is checked on the screen before the next is typed: the
    identification's new length, then a validation phase planned. Under heavy load a run once
    had no validation phase after the keys were typed in one go; which key went astray was not
    seen, so now a missing validation fails here, by name, not 90 s later at the results.
    """
    term.keys("3")
    term.wait_for("predicted σ")  # planned: the screen is up
    time.sleep(0.5)  # a person reads the screen before typing
    term.keys("Tab", "Tab", "C-u", *duration)
    term.wait_for(f"in {duration} s")  # planned once typing pauses, the field still focused
    term.keys("Tab", "C-u", *validation, "Escape")
    term.wait_for(lambda text: re.search(r"validation [\d.]+ m in \d+ s", _flat(text)) is not None)


@pytest.mark.timeout(120)
def test_an_operator_runs_an_experiment_in_a_terminal(terminal, tmp_path):
    term = terminal()  # plain `labtool`, in tmp_path: sessions go to ./sessions
    term.wait_for("1 Setup")
    term.keys("c")
    term.wait_for("connected: firmware K-Team Khepera II")
    _short_path(term, "8", "10")  # 8 s identify; the figure8 validation is one lap (24 s)
    term.keys("4")
    term.wait_for("idle: press s")
    term.keys("s")
    term.wait_for("marker ok")
    # The run ends by itself and the app shows the Results step, its plot drawn a moment after the table.
    text = term.wait_for(lambda t: "ml *" in t and "validation position error" in t, timeout=90)
    assert "true (sim)" in text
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
    term.keys("4", "s")  # the default path: 100 s of identification, far more than the 3 s driven here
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


@pytest.mark.timeout(60)
def test_keys_typed_behind_the_too_small_message_start_nothing(terminal, tmp_path):
    """At 60x15 the layout is hidden: 4 then s (or Enter, c) must not start a run nor connect."""
    term = terminal("tui", "--sessions", str(tmp_path / "sessions"), size=(60, 15))
    term.wait_for("too small for labtool")
    term.keys("4", "s", "Enter", "c", "3", "Enter", "s")
    time.sleep(1.0)
    assert "too small" in term.text() and term.running()
    assert not (tmp_path / "sessions").exists()
    term.tmux("resize-window", "-t", term.name, "-x", "80", "-y", "24", check=True)
    text = term.wait_for(lambda t: "6 Sessions" in t and "not connected" in t)
    assert "not connected" in text  # c typed blind did not connect either
    term.keys("q")


def _flat(text: str) -> str:
    """The screen's words with every run of spaces and line breaks as one space (wrapped lines joined)."""
    return " ".join(text.split())


def _go(term: Terminal, key: str, shown: str) -> str:
    term.keys("Escape", key)
    return term.wait_for(shown)


@pytest.mark.timeout(120)
@pytest.mark.parametrize("size", [(80, 24), (160, 45)], ids=["80x24", "160x45"])
def test_every_step_is_readable_at_80x24_and_160x45(terminal, tmp_path, size):
    """What used to be cut off: the Floor pose button, the circle's warning, the camera step's footer,
    the results' reason for the default and their warnings."""
    from labtool.simulation.sessions import SimulationConfig, simulate_session

    root = tmp_path / "sessions"
    if size == (80, 24):
        config = SimulationConfig(duration=20, validation=10, seed=4)
        simulate_session(root / "20261213T101500Z-generic", config)
    term = terminal("tui", "--sessions", str(root), size=size)
    text = term.wait_for("1 Setup")
    assert "Connect (c)" in text and "marker (robot profile)" in text and "q Quit" in text
    text = _go(term, "2", "Camera calibration")
    assert "Floor pose (f)" in text and "Capture (c)" in text
    text = term.wait_for(lambda t: "p Preview" in t)
    assert "q Quit" in text.rstrip().splitlines()[-1]  # the camera step's footer, whole
    text = _go(term, "3", "predicted σ")
    term.keys("Enter")  # open the identification path's list; a person looks at it, then chooses
    term.wait_for("spin-and-line")
    term.keys("Down", "Down", pause=0.3)
    term.keys("Enter")  # circle
    text = term.wait_for(lambda t: "figure8 path does both)" in _flat(t))  # the circle's warning, to its end
    assert "the path cannot identify them" in _flat(text) and "0.0000 mm" not in text
    text = _go(term, "4", "camera vs nominal odometry")
    assert "space Stop robot" in term.wait_for("space Stop robot").rstrip().splitlines()[-1]
    if size != (80, 24):  # the Results step at 160x45 is pinned by its snapshot; here, the small one
        term.keys("q")
        return
    _go(term, "6", "20261213T101500Z-generic")
    term.keys("o")
    text = term.wait_for(
        lambda t: "ml *" in t and "validation position error" in t and "* the default" in t, timeout=60
    )
    assert "* the default, used for exports: ml" in _flat(text)
    assert "warning:" in text or "no warnings" in text
    assert "Traceback" not in term.text()
    term.keys("q")
