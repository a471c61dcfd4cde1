"""Snapshots of every screen (pytest-textual-snapshot): what the operator sees, pinned.

Deterministic by construction: seeded simulations with fixed folder names, a
relative sessions folder, no serial ports, no clock or timestamp on screen,
and fixed estimates (tui_pilot.RESULTS, a steadily converging live estimate):
these pin the screens, not the estimators, which test_tui_workflow checks
against the simulator's truth.
Update after a deliberate change with `pytest tests/test_tui_snapshots.py
--snapshot-update` and look at the SVGs before committing them.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from textual.pilot import Pilot
from tui_pilot import RESULTS, at_step, until

from labtool.kinematics.params import Params
from labtool.kinematics.profiles import RobotProfile
from labtool.session.events import PoseSample
from labtool.simulation.sessions import DEFAULT_TRUE as TRUTH
from labtool.simulation.sessions import SimulationConfig, simulate_session
from labtool.tui.app import LabtoolApp

SIZE = (100, 30)
SESSION = "20261213T101500Z-generic"


class SteadyEstimate:
    """Stands in for the live RLS: from the nominal values to the truth, the same way every time."""

    def __init__(self, profile: RobotProfile) -> None:
        self.nominal = profile.nominal.as_array()
        self.samples = 0

    def __call__(self, event: object) -> None:
        if isinstance(event, PoseSample):
            self.samples += 1

    def current(self) -> Params | None:
        if self.samples < 40:
            return None
        weight = math.exp(-self.samples / 120.0)
        return Params.from_array(weight * self.nominal + (1 - weight) * TRUTH.as_array())


def _fixed_analysis(folder: Path) -> tuple[dict, dict, Params]:
    t = np.linspace(0.0, 10.0, 200)
    series = {
        "nominal": {"t": t.tolist(), "pos_error": (0.009 * t).tolist()},
        "ml": {"t": t.tolist(), "pos_error": (0.0004 * t).tolist()},
    }
    return RESULTS, series, TRUTH


@pytest.fixture(scope="module")
def saved_sessions(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The two seeded sessions every screen may list, simulated once for the module."""
    root = tmp_path_factory.mktemp("snapshot-sessions")
    simulate_session(root / SESSION, SimulationConfig(duration=20.0, validation=10.0, seed=4))
    simulate_session(
        root / "20261212T090000Z-figure8",
        SimulationConfig(kind="figure8", duration=15.0, validation=0.0, seed=5),
    )
    return root


@pytest.fixture
def lab(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, saved_sessions: Path) -> Path:
    """A lab folder with the two saved sessions (a fresh copy for each test); the app runs in it,
    so every path on screen is relative."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr("labtool.tui.lab.list_serial_ports", lambda: [])
    monkeypatch.setattr("labtool.tui.lab.analyse_session", _fixed_analysis)
    monkeypatch.setattr("labtool.tui.bridge.LiveRls", SteadyEstimate)
    shutil.copytree(saved_sessions, tmp_path / "sessions")
    return tmp_path


def _app() -> LabtoolApp:
    return LabtoolApp(sessions_root=Path("sessions"))


async def _replayed(pilot: Pilot) -> None:
    """Open the newest session at once and wait for its estimates on the Results step."""
    app = pilot.app
    assert isinstance(app, LabtoolApp)
    await pilot.press("6")
    await until(pilot, lambda: getattr(app.screen, "_rows", None), "the session list")
    await pilot.press("o")
    await until(pilot, lambda: app.state.results is not None, "the estimates", timeout=30)
    await at_step(pilot, "results")


@pytest.mark.timeout(60)
def test_setup_screen(lab, snap_compare):
    assert snap_compare(_app(), terminal_size=SIZE)


@pytest.mark.timeout(60)
def test_setup_screen_at_80x24(lab, snap_compare):
    assert snap_compare(_app(), terminal_size=(80, 24))


@pytest.mark.timeout(60)
def test_camera_screen_after_three_views_and_the_floor(lab, snap_compare):
    async def calibrate(pilot: Pilot) -> None:
        app = pilot.app
        assert isinstance(app, LabtoolApp)
        await pilot.press("2")
        await at_step(pilot, "camera")
        for k in range(3):
            await pilot.press("c")
            await until(
                pilot,
                lambda k=k: len(app.state.calibration.views) == k + 1 and not app.screen._busy,
                "a view",
            )
        await pilot.press("f")
        await until(pilot, lambda: app.state.calibration.floor is not None, "the floor pose")

    assert snap_compare(_app(), terminal_size=SIZE, run_before=calibrate)


@pytest.mark.timeout(60)
def test_path_screen_with_its_preview(lab, snap_compare):
    async def plan(pilot: Pilot) -> None:
        app = pilot.app
        assert isinstance(app, LabtoolApp)
        await pilot.press("3")
        await at_step(pilot, "path")
        await until(pilot, lambda: app.state.path_ok, "the planned path")

    assert snap_compare(_app(), terminal_size=SIZE, run_before=plan)


@pytest.mark.timeout(60)
def test_path_screen_refusing_a_path(lab, snap_compare):
    async def refuse(pilot: Pilot) -> None:
        app = pilot.app
        assert isinstance(app, LabtoolApp)
        await pilot.press("3")
        await at_step(pilot, "path")
        app.screen.query_one("#kind").value = "square"
        app.screen.query_one("#side").value = "1.5"
        await until(pilot, lambda: app.state.path_problem is not None, "the refusal")

    assert snap_compare(_app(), terminal_size=SIZE, run_before=refuse)


@pytest.mark.timeout(60)
def test_run_screen_after_a_replay(lab, snap_compare):
    async def back_to_run(pilot: Pilot) -> None:
        await _replayed(pilot)
        await pilot.press("4")
        await at_step(pilot, "run")

    assert snap_compare(_app(), terminal_size=SIZE, run_before=back_to_run)


@pytest.mark.timeout(60)
def test_run_screen_asking_a_taped_length_at_80x24(lab, snap_compare):
    """After a run with taped runs: what the tape should read, the field, one refusal."""
    from labtool.tui.lab import TapedStamp

    async def asking(pilot: Pilot) -> None:
        await back_to_run(pilot)
        app = pilot.app
        assert isinstance(app, LabtoolApp)
        app.state.taped, app.state.taped_total = [TapedStamp(1, 61.52, 69.37, 0.5003)], 2
        app.state.taped_error = "taped run 1: the length 0 must be a positive number of metres, at most 1000"
        app.screen.refresh_view()
        await pilot.pause()

    async def back_to_run(pilot: Pilot) -> None:
        await _replayed(pilot)
        await pilot.press("4")
        await at_step(pilot, "run")

    assert snap_compare(_app(), terminal_size=(80, 24), run_before=asking)


@pytest.mark.timeout(60)
def test_results_screen(lab, snap_compare):
    assert snap_compare(_app(), terminal_size=SIZE, run_before=_replayed)


@pytest.mark.timeout(60)
def test_results_screen_at_80x24(lab, snap_compare):
    assert snap_compare(_app(), terminal_size=(80, 24), run_before=_replayed)


@pytest.mark.timeout(60)
def test_sessions_screen(lab, snap_compare):
    async def listed(pilot: Pilot) -> None:
        app = pilot.app
        assert isinstance(app, LabtoolApp)
        await pilot.press("6")
        await until(pilot, lambda: len(getattr(app.screen, "_rows", ())) == 2, "the session list")

    assert snap_compare(_app(), terminal_size=SIZE, run_before=listed)


@pytest.mark.timeout(60)
def test_help_screen(lab, snap_compare):
    assert snap_compare(_app(), terminal_size=SIZE, press=["question_mark"])


@pytest.mark.timeout(60)
def test_a_terminal_too_small(lab, snap_compare):
    assert snap_compare(_app(), terminal_size=(70, 20))


@pytest.mark.timeout(60)
def test_results_screen_at_160x45(lab, snap_compare):
    assert snap_compare(_app(), terminal_size=(160, 45), run_before=_replayed)


@pytest.mark.timeout(60)
def test_the_question_q_asks_during_a_run(lab, snap_compare):
    async def ask(pilot: Pilot) -> None:
        from labtool.tui.screens.quit import QuitScreen

        await pilot.app.push_screen(QuitScreen())
        await pilot.pause(0.1)

    assert snap_compare(_app(), terminal_size=(80, 24), run_before=ask)
