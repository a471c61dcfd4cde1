"""`labtool run` as an operator meets it: its progress on a terminal, and the drive mode it chooses."""

from __future__ import annotations

import io
import os
import pty
import select
import subprocess
import sys
from pathlib import Path

import pytest

from drivers.sim.khepera import SimulatedKhepera
from drivers.sim.protocol_sim import attach
from labtool.capture.rig import probe_robot
from labtool.commands.run import ProgressPrinter
from labtool.kinematics.profiles import load_profile
from labtool.session.events import Finished, Notice, PhaseStarted, Progress
from protocols.khepera import COMMAND_NOT_FOUND, encode_line

LABTOOL = Path(sys.executable).with_name("labtool")
PROFILE = load_profile("khepera2")


def _read_all(fd: int, proc: subprocess.Popen) -> bytes:
    """Everything written to the pseudo-terminal until the program exits and the line goes quiet."""
    out = b""
    while True:
        ready, _, _ = select.select([fd], [], [], 0.5)
        if ready:
            try:
                chunk = os.read(fd, 65536)
            except OSError:  # EIO: the other end is closed
                break
            if not chunk:
                break
            out += chunk
        elif proc.poll() is not None:
            break
    return out


@pytest.mark.timeout(60)
def test_run_draws_its_progress_bar_on_a_terminal(tmp_path):
    master, slave = pty.openpty()
    proc = subprocess.Popen(
        # Both phases generic: a figure8 validation would be a whole 24 s lap however short it is asked.
        [str(LABTOOL), "run", "--duration", "4", "--validation", "2", "--validation-path", "generic",
         "--out", str(tmp_path / "s")],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=slave,
        env={**os.environ, "COLUMNS": "160", "TERM": "xterm-256color"},
    )
    os.close(slave)
    try:
        shown = _read_all(master, proc).decode("utf-8", "replace")
    finally:
        os.close(master)
        proc.wait(timeout=30)
    assert proc.returncode == 0, shown
    assert "━" in shown and "100%" in shown  # rich.progress's bar, drawn to the end
    assert "identification" in shown and "validation" in shown
    assert "labtool: session complete" in shown and "Traceback" not in shown


def test_without_a_terminal_progress_is_plain_lines():
    stream = io.StringIO()
    printer = ProgressPrinter(stream, every=5.0)
    printer(PhaseStarted(0.0, "identification", {"kind": "generic"}, 10.0))
    for t in range(11):
        printer(Progress(float(t), "identification", t / 10, 16.0, 20.0, 0, 0, 0, "ok"))
    printer(Notice(10.0, "warning", "marker lost for 0.3 s"))
    printer(Finished(10.5, "complete", None, Path("s")))
    lines = stream.getvalue().splitlines()
    assert lines[0] == "labtool: phase identification: generic, 10 s"
    assert [line.split()[1] for line in lines[1:4]] == ["0.0%", "50.0%", "100.0%"]  # every 5 s
    assert lines[-2:] == ["labtool: warning: marker lost for 0.3 s", "labtool: session complete"]
    assert "\x1b" not in stream.getvalue()


class NoPositionTargets(SimulatedKhepera):
    """A firmware that does not know C, as an old or a cloned one may not."""

    def _firmware(self, item, t):  # type: ignore[no-untyped-def]
        if isinstance(item, str) and item.strip().upper().startswith("C"):
            return encode_line(COMMAND_NOT_FOUND)
        return super()._firmware(item, t)


@pytest.mark.parametrize(("robot", "drive"), [(SimulatedKhepera, "horizon"), (NoPositionTargets, "speed")])
def test_a_real_robot_drives_with_a_horizon_when_its_firmware_takes_c(robot, drive):
    sim = robot(seed=1)
    probe = probe_robot(attach(sim), baud=38400, profile=PROFILE)
    assert probe.firmware.startswith("K-Team Khepera II") and probe.drive == drive
    sent = [entry.line for entry in sim.log]
    assert sent[-1].startswith("D,0,0")  # closed with the robot stopped
    assert any(text.startswith("C,") for text in sent)
