"""Shared fixtures: simulated sessions are cheap (a fraction of a second), so tests make their own."""

from __future__ import annotations

import contextlib
import os
import signal
import time
import uuid
from pathlib import Path

import pytest

# One thread per BLAS and OpenCV call. `make test` runs pytest workers on two cores, and each
# library's own pool of a thread per core had four threads fight over two (with two workers): the
# estimation tests took 40-70 % longer under `-n 2`, the vision tests ~10 %. The test problems are
# small, so one thread is not slower on its own either. Set before numpy or cv2 is first imported
# (no plugin imports them earlier), and inherited by the xdist workers and by every labtool process
# a test starts.
for _variable in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENCV_FOR_THREADS_NUM"):
    os.environ.setdefault(_variable, "1")

from labtool.simulation.sessions import SimulationConfig, simulate_session  # noqa: E402

FIXTURES = Path(__file__).resolve().parent / "fixtures"
FOREIGN_SESSION = FIXTURES / "foreign-session"


@pytest.fixture
def foreign_session() -> Path:
    """A session folder written by another tool (tests/fixtures/README.md)."""
    return FOREIGN_SESSION


@pytest.fixture
def make_session(tmp_path: Path):
    """make_session(name, **SimulationConfig fields) -> folder of a freshly simulated session."""

    def make(name: str = "sim", **config) -> Path:
        return simulate_session(tmp_path / name, SimulationConfig(**config))

    return make


# ----------------------------------------------------------------------------- no process left behind

# `make test` must end with nothing of its own still running: a leaked app or robot server keeps a
# port, a pseudo-terminal or a CPU busy long after the run reported success, and the next run's
# timing tests pay for it. The controller (the xdist one, or the only process of a plain run)
# marks its environment with a token that every worker, subprocess and tmux server the tests
# start inherits; at the very end, whatever still carries the token leaked.
RUN_TOKEN = "LABTOOL_TEST_RUN"
LEAK_GRACE = 3.0  # s: time for a process that is on its way out (a worker, a hung-up app) to go


def _is_controller(config: pytest.Config) -> bool:
    return not hasattr(config, "workerinput")


def pytest_configure(config: pytest.Config) -> None:
    if _is_controller(config):
        # A new token even when one is inherited: a pytest run inside a test guards its own.
        os.environ[RUN_TOKEN] = uuid.uuid4().hex


def _carriers(token: str) -> dict[int, str]:
    """Live processes, other than this one, whose environment carries `token`: pid -> command line."""
    needle = f"\0{RUN_TOKEN}={token}\0".encode()
    found = {}
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit() or int(proc.name) == os.getpid():
            continue
        try:
            if needle not in b"\0" + (proc / "environ").read_bytes():
                continue
            if (proc / "stat").read_text().rsplit(")", 1)[1].split()[0] == "Z":
                continue  # already dead, waiting for its parent: nothing runs
            cmdline = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:  # gone meanwhile, or another user's
            continue
        found[int(proc.name)] = cmdline.strip()
    return found


@pytest.hookimpl(wrapper=True)
def pytest_sessionfinish(session: pytest.Session):
    # After every other sessionfinish: xdist's shuts its workers down and waits for them there.
    result = yield
    token = os.environ.get(RUN_TOKEN)
    if not _is_controller(session.config) or not token:
        return result
    deadline = time.monotonic() + LEAK_GRACE
    while (leaked := _carriers(token)) and time.monotonic() < deadline:
        time.sleep(0.1)
    if not leaked:
        return result
    for pid in _carriers(token):  # those still there now, so that a reused pid is not hit
        with contextlib.suppress(OSError):
            os.kill(pid, signal.SIGKILL)
    reporter = session.config.pluginmanager.get_plugin("terminalreporter")
    if reporter is not None:
        reporter.write_line("")  # ends the progress line
        reporter.write_sep("=", f"{len(leaked)} process(es) of the tests still running (killed)", red=True)
    for pid, cmdline in sorted(leaked.items()):
        (reporter.write_line if reporter is not None else print)(f"leaked process {pid}: {cmdline}")
    if session.exitstatus in (pytest.ExitCode.OK, pytest.ExitCode.NO_TESTS_COLLECTED):
        session.exitstatus = pytest.ExitCode.TESTS_FAILED
    return result
