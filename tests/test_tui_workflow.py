"""The app driven like an operator would, against the simulated robot and camera in fast mode.

Keys for navigation and actions, typed values in the form fields; the
assertions are on the folder the run saved (read back with a fresh
`session.load`) and on the estimates the Results screen shows, against the
simulator's truth.
"""

from __future__ import annotations

import json
import re

import pytest
from textual.widgets import DataTable, Input, Static
from tui_pilot import at_step, run_over, screen_text, sync, tap, until

from labtool.cli import main
from labtool.export.tables import (
    parameter_header,
    parameter_rows,
    title_line,
    validation_marker_lines,
    validation_rows,
)
from labtool.kinematics.profiles import load_profile
from labtool.session.reader import load
from labtool.tui.app import LabtoolApp
from labtool.vision.camera_model import CameraModel

SIZE = (100, 30)
PROFILE_NOMINAL = load_profile("khepera2").nominal


def _ports(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr("labtool.tui.lab.list_serial_ports", lambda: [])


async def _type(pilot, app: LabtoolApp, selector: str, text: str) -> None:
    """Focus a field, clear it and type, as a person would; Escape leaves it.

    The keys are tapped (tui_pilot.tap): the Path step plans its preview between keys, which
    would make `Pilot.press` wait up to two seconds a key. A character goes into the field at
    once, while End, Ctrl+U and Escape act as bindings after bubbling up from it: each of those
    is waited for before the next key, as a person looks at the field before typing on.
    """
    field = app.screen.query_one(selector, Input)
    field.focus()
    await until(pilot, lambda: app.focused is field, f"{selector} to take the focus")
    await tap(pilot, "end")
    await until(pilot, lambda: field.cursor_position == len(field.value), f"the end of {selector}")
    await tap(pilot, "ctrl+u")
    await until(pilot, lambda: field.value == "", f"{selector} cleared")
    for char in text:
        await tap(pilot, char)
    await until(pilot, lambda: field.value == text, f"{text!r} typed in {selector}")
    await tap(pilot, "escape")
    await until(pilot, lambda: app.focused is not field, f"{selector} left")


async def _plan_short(
    pilot, app: LabtoolApp, duration: str = "8", validation: str = "10", validation_kind: str | None = None
) -> None:
    await pilot.press("3")
    await at_step(pilot, "path")
    await _type(pilot, app, "#duration", duration)
    await _type(pilot, app, "#validation", validation)
    if validation_kind is not None:  # after the typing: its re-planning must not land between two keys
        app.screen.query_one("#validation-kind").value = validation_kind
    kind = validation_kind or app.state.path.validation_path
    await until(
        pilot,
        lambda: (
            app.state.path.duration == float(duration)
            and app.state.path.validation == float(validation)
            and app.state.path.validation_path == kind
            and app.state.path_ok
        ),
        "the short path to be planned and accepted",
    )


@pytest.mark.timeout(120)
@sync
async def test_whole_workflow_saves_a_session_and_shows_estimates_near_the_truth(tmp_path, monkeypatch):
    _ports(monkeypatch)
    monkeypatch.chdir(tmp_path)  # the profile's name is typed relative to where the app runs
    app = LabtoolApp(sessions_root=tmp_path / "sessions")
    async with app.run_test(size=SIZE) as pilot:
        # 1 Setup: the simulated robot is preselected; connect reads its firmware.
        assert app.current_step == "setup"
        await tap(pilot, "c")  # keys that start a worker are tapped, and what they do waited for
        await until(pilot, lambda: app.state.firmware, "the robot's firmware version")
        assert "Khepera II" in app.state.firmware
        assert "connected: firmware K-Team Khepera II" in screen_text(app)

        # 2 Camera: eight board views, then the floor pose, then save the profile.
        await pilot.press("2")
        await at_step(pilot, "camera")
        work = app.state.calibration
        for k in range(8):
            await tap(pilot, "c")
            await until(pilot, lambda k=k: len(work.views) == k + 1 and not app.screen._busy, f"view {k + 1}")
        assert work.intrinsics is not None and work.intrinsics.rms_px < 0.3
        assert re.search(r"RMS 0\.\d{3} px, fx 6\d\d\.\d px", screen_text(app))
        await tap(pilot, "f")
        await until(pilot, lambda: work.floor is not None and not app.screen._busy, "the floor pose")
        assert work.floor.floor_error_m < 0.002
        assert "floor error 0." in screen_text(app)
        profile = tmp_path / "camera.json"
        await _type(pilot, app, "#profile-path", "camera.json")
        await pilot.click("#save-profile")
        await until(pilot, profile.exists, "the saved camera profile")
        saved = CameraModel.load(profile)
        assert saved.has_floor and saved.marker_height == pytest.approx(0.035)
        assert abs(saved.K[0, 0] - 687.5) < 5  # the simulated camera: 1100 px at 1024 wide is 687.5 at 640

        # 3 Path: short phases: 8 s identify within 0.05 %; the validation on another generic path
        # (a figure8, the default after generic, is one 24 s lap however short it is asked).
        await _plan_short(pilot, app, validation_kind="generic")
        await until(pilot, lambda: "predicted σ (CRLB" in screen_text(app), "the predicted σ")

        # 4 Run: start with s; the run ends by itself and the app shows the Results step.
        await pilot.press("4")
        await at_step(pilot, "run")
        await tap(pilot, "s")  # from here the run keeps the CPU busy: keys are tapped
        await until(pilot, lambda: app.state.run.status == "recording", "the run to start", timeout=20)
        await until(pilot, lambda: app.state.run.progress is not None, "a progress report", timeout=20)
        await until(pilot, lambda: "marker ok" in screen_text(app), "the marker's status on the Run step")
        await until(pilot, lambda: app.state.results is not None, "the estimates", timeout=100)
        await at_step(pilot, "results")
        run = app.state.run
        assert run.status == "complete" and run.estimates

        # The saved session, read back by a fresh reader.
        folder = run.folder
        assert folder is not None and folder.parent == tmp_path / "sessions"
        data = load(folder)
        assert data.status == "complete"
        assert data.phase_names == ("identification", "validation")
        assert data.manifest["software"]["component"] == "tui"
        assert data.phase("identification").duration == pytest.approx(8.0, abs=0.8)
        # The camera tracked all along (20 Hz), and the Run step plotted every pose the session holds.
        driven = data.phase("identification").duration + data.phase("validation").duration
        assert len(run.camera_x) == int(data.poses.is_ok.sum()) > 0.9 * 20.0 * driven
        truth = data.truth
        assert truth is not None

        # What the Results screen shows: the ml row, within 0.2 % of the truth, and results.json beside.
        table = app.screen.query_one("#params", DataTable)
        rows = {str(table.get_row_at(r)[0]): table.get_row_at(r) for r in range(table.row_count)}
        assert "ml *" in rows and "true (sim)" in rows
        shown = [float(str(cell).split(" ± ")[0]) / 1000 for cell in rows["ml *"][1:4]]
        for value, true in zip(shown, truth.as_array(), strict=True):
            assert value == pytest.approx(true, rel=2e-3)
        saved_results = json.loads((folder / "results.json").read_text())
        assert saved_results["default"] == "ml"
        assert saved_results["methods"]["ml"]["r_right"] == pytest.approx(shown[0], abs=1e-7)
        text = screen_text(app)
        assert "ml *" in text and "identifiable" in text and "validation position error" in text
        assert max(app.state.series["ml"]["t"]) > 5  # Fig. 10 covers the validation phase

        # Export for ROS: the file lands in the session with the shown estimate's multipliers.
        await tap(pilot, "e")
        ros = folder / "odometry.ros.yaml"
        await until(pilot, ros.exists, "the ROS YAML export")
        text = ros.read_text()
        assert "diff_drive_controller" in text
        radius = 0.5 * (PROFILE_NOMINAL.r_right + PROFILE_NOMINAL.r_left)
        # The table shows 4 decimals in mm, the file 6 in the multiplier: compare the numbers, not digits.
        written = float(text.split("right_wheel_radius_multiplier:")[1].split()[0])
        assert written == pytest.approx(shown[0] / radius, abs=1e-5)


@pytest.mark.timeout(90)
@pytest.mark.parametrize("key", ["space", "escape"])
@sync
async def test_space_or_escape_stops_the_robot_at_once_and_the_session_says_why(tmp_path, monkeypatch, key):
    _ports(monkeypatch)
    app = LabtoolApp(sessions_root=tmp_path / "sessions")
    async with app.run_test(size=SIZE) as pilot:
        await pilot.press("4")  # the default path: 100 s of identification, far more than is driven here
        await at_step(pilot, "run")
        await tap(pilot, "s")  # from here the run keeps the CPU busy: keys are tapped
        await until(
            pilot,
            lambda: app.state.run.progress is not None and app.state.run.progress.phase == "identification",
            "the identification phase",
            timeout=30,
        )
        await tap(pilot, key)
        await until(pilot, lambda: not app.state.run.active, "the run to stop", timeout=20)
        await run_over(pilot)
        folder = app.state.run.folder
        assert app.state.run.status == "aborted"
        assert "stopped by the operator" in screen_text(app)
    data = load(folder)
    assert data.status == "aborted" and data.manifest["reason"] == "stopped by the operator"
    assert any(e["kind"] == "robot_stop" for e in data.events)
    assert (data.commands.left[-1], data.commands.right[-1]) == (0, 0)
    assert data.phase("identification").duration < 30  # it did not drive the planned 100 s


@pytest.mark.timeout(60)
@sync
async def test_a_path_that_leaves_the_arena_is_refused_with_the_reason(tmp_path, monkeypatch, capsys):
    _ports(monkeypatch)
    app = LabtoolApp(sessions_root=tmp_path / "sessions")
    async with app.run_test(size=SIZE) as pilot:
        await pilot.press("3")
        await at_step(pilot, "path")
        app.screen.query_one("#kind").value = "square"
        await _type(pilot, app, "#side", "1.5")
        await until(pilot, lambda: app.state.path_problem is not None, "the refusal")
        assert "would leave the camera's view" in app.state.path_problem
        assert "refused: the square path would leave the camera's view" in screen_text(app)
        await pilot.press("4", "s")
        await pilot.pause(0.3)
        assert app.state.run.status == "idle"  # nothing started
        assert not (tmp_path / "sessions").exists()
        # A number out of range: the form says what `labtool run` says, from the same check.
        await pilot.press("3")
        await at_step(pilot, "path")
        await _type(pilot, app, "#duration", "0.5")
        await until(pilot, lambda: "must be at least" in screen_text(app), "the form's complaint")
        shown = screen_text(app)
    assert main(["run", "--duration", "0.5"]) == 2
    said = capsys.readouterr().err.strip().removeprefix("labtool: ")
    assert said == "the duration must be at least 1 s" and said in shown


@pytest.mark.timeout(60)
@sync
async def test_a_saved_session_replays_through_the_run_and_results_views(
    tmp_path, make_session, monkeypatch, capsys
):
    _ports(monkeypatch)
    root = tmp_path / "sessions"
    root.mkdir()
    folder = make_session("sessions/20261213T101500Z-generic", duration=20.0, validation=10.0, seed=4)
    data = load(folder)
    app = LabtoolApp(sessions_root=root)
    async with app.run_test(size=SIZE) as pilot:
        await pilot.press("6")
        await until(pilot, lambda: "20261213T101500Z-generic" in screen_text(app), "the session in the list")
        await pilot.press("o")  # open at once
        await until(pilot, lambda: app.state.results is not None, "the replay's estimates", timeout=40)
        await at_step(pilot, "results")
        run = app.state.run
        assert run.replay and run.status == "complete"
        assert len(run.camera_x) == int(data.poses.is_ok.sum())
        assert [p.name for p in run.phases] == ["identification", "validation"]
        ml = app.state.results["methods"]["ml"]
        assert ml["r_left"] == pytest.approx(data.truth.r_left, rel=3e-3)
        assert "20261213T101500Z-generic" in screen_text(app)
        shown = {n: _cells(app.screen.query_one(f"#{n}", DataTable)) for n in ("params", "validation")}
        title = screen_text(app)
    # The app's tables are the formatter's rows of the object `labtool estimate --json` prints.
    assert main(["estimate", str(folder), "--json"]) == 0
    obj = json.loads(capsys.readouterr().out)
    assert shown["params"] == parameter_rows(obj, truth=data.truth)[1]
    assert shown["validation"] == validation_rows(obj)[1] and len(shown["validation"]) >= 3
    assert title_line(obj) in title


def _cells(table: DataTable) -> list[list[str]]:
    return [[str(cell) for cell in table.get_row_at(r)] for r in range(table.row_count)]


@pytest.mark.timeout(30)
@sync
async def test_a_small_terminal_shows_a_message_instead_of_the_layout(tmp_path, monkeypatch):
    _ports(monkeypatch)
    app = LabtoolApp(sessions_root=tmp_path)
    async with app.run_test(size=(70, 20)) as pilot:
        await pilot.pause(0.2)
        text = screen_text(app)
        assert "too small for labtool" in text and "80 columns x 24 rows" in text
        assert "Connect" not in text
        await pilot.resize_terminal(100, 30)
        await pilot.pause(0.2)
        text = screen_text(app)
        assert "too small" not in text and "Connect" in text


@pytest.mark.timeout(30)
@sync
async def test_help_and_the_command_palette_are_reachable_from_the_keyboard(tmp_path, monkeypatch):
    _ports(monkeypatch)
    app = LabtoolApp(sessions_root=tmp_path)
    async with app.run_test(size=SIZE) as pilot:
        await pilot.press("question_mark")
        await pilot.pause(0.2)
        assert "stop the robot at once" in screen_text(app)
        await pilot.press("escape")
        await pilot.pause(0.1)
        assert app.current_step == "setup" and "stop the robot at once" not in screen_text(app)
        await pilot.press("ctrl+p")
        await pilot.pause(0.2)
        await pilot.press(*"Step 5", "enter")
        await at_step(pilot, "results")
        assert "no results yet" in screen_text(app)


@pytest.mark.timeout(90)
@sync
async def test_the_operator_drives_a_phase_with_the_arrow_keys_and_ends_it(tmp_path, monkeypatch):
    _ports(monkeypatch)
    app = LabtoolApp(sessions_root=tmp_path / "sessions")
    async with app.run_test(size=SIZE) as pilot:
        await pilot.press("3")
        await at_step(pilot, "path")
        app.screen.query_one("#kind").value = "operator"
        await _type(pilot, app, "#validation", "0")
        await until(
            pilot,
            lambda: (
                app.state.path.kind == "operator" and app.state.path.validation == 0 and app.state.path_ok
            ),
            "the operator path",
        )
        # The plan is redrawn after the state changes (a moment later on a busy machine).
        await until(pilot, lambda: "e ends the phase" in screen_text(app), "the operator's keys on the plan")
        await pilot.press("4")
        await at_step(pilot, "run")
        await tap(pilot, "s")  # from here the run keeps the CPU busy: keys are tapped
        await until(
            pilot,
            lambda: app.state.run.progress is not None and app.state.run.progress.phase == "identification",
            "the identification phase",
            timeout=30,
        )
        for key in ("up", "up", "left"):  # the app's own bindings: each acts as it is taken in
            await tap(pilot, key)
        start = app.state.run.progress.t
        await until(
            pilot, lambda: app.state.run.progress.t > start + 1.0, "a second of driving", timeout=30
        )
        await tap(pilot, "e")
        await until(
            pilot, lambda: not app.state.run.active, "the phase to end and the run to finish", timeout=30
        )
        await run_over(pilot)
        assert app.state.run.status == "complete"
        folder = app.state.run.folder
    data = load(folder)
    assert data.status == "complete"
    phase = data.phase("identification")
    assert phase.kind == "operator" and phase.info["drive"] == "open-loop"
    ident = data.select(phase)
    assert (
        ident.commands.left.max() > 0 and ident.commands.right.max() > ident.commands.left.max()
    )  # left turn
    assert (
        ident.encoders.right[-1] - ident.encoders.right[0] > ident.encoders.left[-1] - ident.encoders.left[0]
    )
    assert (data.commands.left[-1], data.commands.right[-1]) == (0, 0)


@pytest.mark.timeout(60)
@sync
async def test_a_session_of_positions_without_a_heading_replays_and_shows_mls_estimate(
    tmp_path, make_session, monkeypatch
):
    """Positions only (theta NaN throughout): the Run view draws them, the Results view shows ml and
    the methods that did not run, nothing raises."""
    _ports(monkeypatch)
    root = tmp_path / "sessions"
    root.mkdir()
    folder = make_session(
        "sessions/20261213T111500Z-positions",
        duration=20.0,
        validation=10.0,
        seed=5,
        reference="positions",
        camera_period=0.2,
    )
    data = load(folder)
    app = LabtoolApp(sessions_root=root)
    async with app.run_test(size=SIZE) as pilot:
        await pilot.press("6")
        name = "20261213T111500Z-positions"
        await until(pilot, lambda: name in screen_text(app), "the session in the list")
        await pilot.press("o")
        await until(pilot, lambda: app.state.results is not None, "the replay's estimates", timeout=40)
        await at_step(pilot, "results")
        run = app.state.run
        assert run.replay and run.status == "complete"
        assert len(run.camera_x) == int(data.poses.is_ok.sum())
        results = app.state.results
        assert list(results["methods"]) == ["ml"] and "paper" in results["not_run"]
        ml = results["methods"]["ml"]
        assert abs(ml["wheelbase"] - data.truth.wheelbase) < 3.5 * ml["std"]["wheelbase"]
        text = screen_text(app)
        assert "positions only" in text
        await pilot.press("4")  # back to the Run view: the positions without headings drawn
        await at_step(pilot, "run")
        assert app.state.run is run and "Traceback" not in screen_text(app)


@pytest.mark.timeout(60)
@sync
async def test_results_of_a_skid_steer_s_lidar_name_its_wheelbase_marker_and_pose_source(
    tmp_path, make_session, monkeypatch
):
    """A saved session of a scan matcher on a robot with two wheels a side: the Results step's table
    says "eff. wheelbase mm" as `labtool estimate` does, its lines the marker pose the validation
    used and the scan matcher's noise; without the averaged sides the plain header is back."""
    _ports(monkeypatch)
    root = tmp_path / "sessions"
    cfg = {"duration": 12.0, "validation": 6.0, "seed": 4, "reference": "lidar", "camera_period": 0.1}
    lidar = make_session("sessions/20261213T121500Z-lidar", **cfg)
    manifest = json.loads((lidar / "session.json").read_text())
    manifest["source"] = {"kind": "csv", "wheels": {"wheels_per_side": [2, 2]}}  # averaged sides
    (lidar / "session.json").write_text(json.dumps(manifest))
    app = LabtoolApp(sessions_root=root)
    async with app.run_test(size=SIZE) as pilot:
        await tap(pilot, "6")
        await until(pilot, lambda: getattr(app.screen, "_rows", None), "the session list")
        await tap(pilot, "o")
        await until(pilot, lambda: app.state.results is not None, "the estimates", timeout=40)
        await at_step(pilot, "results")
        results = app.state.results
        table = app.screen.query_one("#params", DataTable)
        header = [str(c.label) for c in table.ordered_columns]
        assert header == parameter_header(results) and header[3] == "eff. wheelbase mm"
        lines = str(app.screen.query_one("#warnings", Static).render()).splitlines()
        assert validation_marker_lines(results)[0] in lines
        assert "(ml's fit)" in validation_marker_lines(results)[0]
        assert any("scan matcher noise (" in line for line in lines) and not any("camera" in x for x in lines)
        text = screen_text(app)
        assert "eff. wheelbase mm" in text  # drawn, its cells as wide as the column's widest
        assert parameter_rows(results)[1][1][3] in text  # paper's wheelbase ± its std, whole

        # The same results of one wheel a side (as the camera sessions are): the plain header back.
        app.state.results = {**results, "data": {**results["data"], "wheelbase": None}}
        app.screen.refresh_view()
        await pilot.pause()
        header = [str(c.label) for c in table.ordered_columns]
        assert header[3] == "wheelbase mm" and "eff." not in screen_text(app)
