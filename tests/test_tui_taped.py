"""The app's taped-run step (issue 23): drive straight, measure, type the length.

Pilot drives the app on the simulated robot and camera (fast mode): a short identification, then
two taped runs; the first waits for `g`, the second is skipped with `e`. Once the run is over the
Run step asks what the tape reads, refuses what is not a length in one sentence, and writes the
length into the session (labtool.session.amend, as `labtool session add-distance`): a fresh
reader loads it, stamped where the robot stood still.
"""

from __future__ import annotations

import json

import pytest
from textual.widgets import Input, Static
from tui_pilot import at_step, run_over, screen_text, sync, tap, until

from labtool.kinematics.odometry import wheel_angles
from labtool.session.distances import REST_TRAVEL, REST_WINDOW, rolled
from labtool.session.reader import load
from labtool.tui.app import LabtoolApp

SIZE = (100, 30)


async def _type(pilot, selector: str, text: str, *, submit: bool = False) -> None:
    """Put `text` in a field and leave it with Enter or Escape, as a person ends typing."""
    field = pilot.app.screen.query_one(selector, Input)
    field.focus()
    field.value = text
    await tap(pilot, "enter" if submit else "escape")
    if not submit:
        await until(pilot, lambda: pilot.app.focused is not field, f"{selector} to be left")


@pytest.mark.timeout(60)
@sync
async def test_a_taped_run_is_driven_on_g_measured_typed_and_saved(tmp_path, monkeypatch):
    monkeypatch.setattr("labtool.tui.lab.list_serial_ports", lambda: [])
    app = LabtoolApp(sessions_root=tmp_path / "sessions")
    toasts: list[str] = []
    app.notify = lambda message, **_: toasts.append(str(message))  # type: ignore[method-assign]
    state = app.state
    async with app.run_test(size=SIZE) as pilot:
        await tap(pilot, "3")
        await at_step(pilot, "path")
        for selector, text in (("#duration", "1"), ("#validation", "0"), ("#taped-runs", "2"),
                               ("#taped-length", "0.1")):
            app.screen.query_one(selector, Input).value = text  # typed at once: one plan after them
        planned = lambda: state.path.taped_length == 0.1 and state.path.validation == 0 and state.path_ok  # noqa: E731
        await until(pilot, planned, "the path with taped runs")
        verdict = lambda: app.screen.query_one("#path-verdict", Static).render().plain  # noqa: E731
        await until(pilot, lambda: "tape 0.1 m" in verdict(), "the verdict drawn for the new plan")
        assert "each taped run waits on the Run step" in verdict()
        await tap(pilot, "4")
        await at_step(pilot, "run")
        await tap(pilot, "s")
        await until(pilot, lambda: app.waiting_tape() is not None, "the first taped run to wait", timeout=30)
        await until(pilot, lambda: "1 of 2: mark the floor under the axle midpoint" in screen_text(app),
                    "the operator told what to do")
        footer = lambda: screen_text(app).splitlines()[-1].replace(" ", "")  # noqa: E731
        # The footer shows the step's keys once it has redrawn: waited for, not read at once.
        await until(pilot, lambda: "gDrivestraight" in footer(), "the footer's g key")
        assert "eEndphase" in footer()
        await tap(pilot, "g")
        await until(pilot, lambda: (app.waiting_tape() or (0,))[0] == 2, "the second taped run", timeout=30)
        await tap(pilot, "e")
        await until(pilot, lambda: bool(state.taped), "the length asked", timeout=30)
        await run_over(pilot)
        assert app.current_step == "run" and "taped run 2 skipped" in toasts
        folder = state.taped_folder
        stamp = state.taped[0]
        asked = "taped run 1 of 1: the robot stood still at"
        await until(pilot, lambda: asked in screen_text(app), "the length asked on the screen")
        assert "rolled 0.10" in screen_text(app)
        assert app.focused is app.screen.query_one("#tape-metres")
        for typed, words in (("0", "the length 0 must be a positive number of metres"),
                             ("100", "100 m is more than 50% off the 0.10")):
            await _type(pilot, "#tape-metres", typed, submit=True)
            await until(pilot, lambda w=words: w in (state.taped_error or ""), f"{typed!r} refused")
            assert "taped run 1: " + words in screen_text(app).replace("\n", " ")
        assert "distances" not in json.loads((folder / "session.json").read_text())
        await _type(pilot, "#tape-metres", "0.1012", submit=True)
        await until(pilot, lambda: not state.taped, "the length saved")
        assert not app.screen.query_one("#tape-box").display
    data = load(folder)  # a fresh reader
    assert [(d.t0, d.t1, d.metres, d.std) for d in data.distances] == [(stamp.t0, stamp.t1, 0.1012, 0.001)]
    assert data.phase_names == ("identification", "tape", "tape")
    enc = data.encoders
    right, left = wheel_angles(enc.right, data.ticks_per_rev), wheel_angles(enc.left, data.ticks_per_rev)
    for end in (stamp.t0, stamp.t1):  # stamped at rest
        assert rolled(enc.t, right, left, end - REST_WINDOW, end + REST_WINDOW, data.nominal) <= REST_TRAVEL
