"""The app as an operator meets it: mistakes that must not end it, keys that must not start a run.

Pilot drives the app on the simulated robot and camera (fast mode). Each bad file, folder,
port or number an operator may type gets one sentence on the screen and the app goes on;
behind the "too small" message only the keys that stop the robot act; `q` during a run
stops the robot and asks; every action is in the palette; Enter in a field does its job.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from textual.widgets import Input, Static
from tui_pilot import at_step, run_over, screen_text, sync, tap, until

from labtool.session.reader import load
from labtool.tui.app import PALETTE_ACTIONS, LabtoolApp
from labtool.tui.screens.quit import QuitScreen
from labtool.tui.widgets.toggles import Check, Radio

SIZE = (100, 30)


class Toasts(list):
    """Every notification the app raised: (title, message, severity)."""

    def __call__(self, message: str, *, title: str = "", severity: str = "information", **_: object) -> None:
        self.append((title, str(message), severity))

    def failures(self) -> list[str]:
        return [m for t, m, _ in self if t.endswith(": failed")]


def _app(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> tuple[LabtoolApp, Toasts]:
    monkeypatch.setattr("labtool.tui.lab.list_serial_ports", lambda: [])
    app = LabtoolApp(sessions_root=tmp_path / "sessions")
    toasts = Toasts()
    app.notify = toasts  # type: ignore[method-assign]
    return app, toasts


# Keys are tapped (tui_pilot.tap), not pressed: a run, the Path step's preview and the camera's
# captures keep a worker on the CPU, and Pilot.press would wait up to two seconds a key. What each
# key must have done before the next is waited for.


async def _type(pilot, selector: str, text: str, *, submit: bool = False) -> None:
    """Put `text` in a field and leave it with Enter (`submit`) or Escape, as a person ends typing.

    The value is set, not typed key by key: what is tested is what the field does with it. After
    Escape the field is left; what Enter does, the caller waits for.
    """
    field = pilot.app.screen.query_one(selector, Input)
    field.focus()
    field.value = text
    await tap(pilot, "enter" if submit else "escape")
    if not submit:
        await until(pilot, lambda: pilot.app.focused is not field, f"{selector} to be left")


async def _go(pilot, key: str, step: str) -> None:
    """Out of any field first (Escape), then a step key, which is one only outside a field.

    On the Run step Escape is the stop key, not "leave field", and a button may keep the focus:
    what is waited for is that no text field holds it.
    """
    await tap(pilot, "escape")
    await until(pilot, lambda: not isinstance(pilot.app.focused, Input), "out of any field")
    await tap(pilot, key)
    await at_step(pilot, step)


async def _port_field_open(pilot) -> None:
    """After choosing the robot on a port: the choice taken in and the port field enabled."""
    app = pilot.app
    field = app.screen.query_one("#port", Input)
    await until(pilot, lambda: not app.state.robot.simulated and not field.disabled, "the port field")


async def _plan(pilot, duration: str, validation: str) -> None:
    app = pilot.app
    await _go(pilot, "3", "path")
    await _type(pilot, "#duration", duration)
    await _type(pilot, "#validation", validation)
    await until(pilot, lambda: app.state.path.duration == float(duration) and app.state.path_ok, "the path")


async def _start(pilot) -> None:
    """Start the run from the Run step; from here on keys are tapped (tui_pilot.tap): the run is busy.

    Without a visit to the Path step the run is the default path's (100 s of identification, then
    60 s of validation), far longer than the tests that stop it let it go.
    """
    app = pilot.app
    await _go(pilot, "4", "run")
    await tap(pilot, "s")
    await until(
        pilot,
        lambda: app.state.run.progress is not None and app.state.run.progress.phase == "identification",
        "the identification phase",
        timeout=30,
    )


def _bad_file(kind: str, folder: Path, name: str) -> Path:
    path = folder / name
    if kind == "image":
        path = folder / "fig0.png"
        cv2.imwrite(str(path), (np.random.default_rng(1).random((60, 80)) * 255).astype(np.uint8))
    elif kind == "folder":
        path.mkdir()
    elif kind == "fifo":
        os.mkfifo(path)
    elif kind == "file":
        path.write_text("not a device\n")
    return path


# --------------------------------------------------------------------------- keys that must not act


@pytest.mark.timeout(90)
@sync
async def test_behind_the_too_small_message_only_stopping_keys_act(tmp_path, monkeypatch):
    app, _ = _app(tmp_path, monkeypatch)
    async with app.run_test(size=(60, 15)) as pilot:
        await pilot.pause(0.2)
        assert "too small" in screen_text(app)
        await pilot.press("4", "s", "enter", "c", "3", "n", "ctrl+p")
        await pilot.pause(0.3)
        assert app.state.run.status == "idle" and app.current_step == "setup" and app.state.firmware is None
        assert not (tmp_path / "sessions").exists()  # nothing was started blind
        await pilot.resize_terminal(*SIZE)
        await _start(pilot)
        await pilot.resize_terminal(60, 15)
        await until(pilot, lambda: app.too_small and "too small" in screen_text(app), "the message again")
        await tap(pilot, "space")  # the one thing that must work behind the message
        await until(pilot, lambda: not app.state.run.active, "the robot to stop", timeout=20)
        await run_over(pilot)
        folder = app.state.run.folder
    data = load(folder)
    assert data.status == "aborted" and data.manifest["reason"] == "stopped by the operator"
    assert (data.commands.left[-1], data.commands.right[-1]) == (0, 0)


@pytest.mark.timeout(90)
@pytest.mark.parametrize("answer", ["n", "y"])
@sync
async def test_q_during_a_run_stops_the_robot_at_once_and_asks_before_leaving(tmp_path, monkeypatch, answer):
    app, _ = _app(tmp_path, monkeypatch)
    async with app.run_test(size=SIZE) as pilot:
        await _start(pilot)
        await tap(pilot, "q")
        await until(pilot, lambda: not app.state.run.active, "the robot to stop", timeout=20)
        await until(pilot, lambda: isinstance(app.screen, QuitScreen), "the question")
        assert "Quit labtool?" in screen_text(app)
        await run_over(pilot)  # the answer comes once the app has taken in the run's end
        folder = app.state.run.folder
        await tap(pilot, answer)
        if answer == "n":
            await until(pilot, lambda: not isinstance(app.screen, QuitScreen), "the question to go")
            assert app.current_step == "run" and app.is_running
            await tap(pilot, "q")  # no run now: q quits at once
        await until(pilot, lambda: not app.is_running, "the app to end", timeout=20)
    data = load(folder)
    assert data.status == "aborted" and data.manifest["reason"] == "stopped by the operator (quit)"
    assert data.phase("identification").duration < 30


@pytest.mark.timeout(30)
@sync
async def test_focus_starts_where_down_and_enter_cannot_connect(tmp_path, monkeypatch):
    app, _ = _app(tmp_path, monkeypatch)
    async with app.run_test(size=SIZE) as pilot:
        await at_step(pilot, "setup")
        assert app.focused is not None and app.focused.id == "robot-kind"
        await pilot.press("down", "enter")  # moves to the other kind and chooses it: no connection
        await pilot.pause(0.5)
        assert app.state.firmware is None and "connecting" not in screen_text(app)
        assert not app.state.robot.simulated  # what Down-Enter did: chose the serial robot


@pytest.mark.timeout(30)
@sync
async def test_radio_buttons_and_checkboxes_show_their_state_in_the_glyph(tmp_path, monkeypatch):
    app, _ = _app(tmp_path, monkeypatch)
    async with app.run_test(size=SIZE) as pilot:
        await at_step(pilot, "setup")
        on, off = app.screen.query_one("#robot-sim", Radio), app.screen.query_one("#robot-serial", Radio)
        assert on.value and not off.value
        assert "●" in str(on.render()) and "●" not in str(off.render())
        box = app.screen.query_one("#realtime", Check)
        assert "X" not in str(box.render()).replace("Khepera", "")  # unticked
        box.value = True
        assert "X" in str(box.render())


@pytest.mark.timeout(60)
@sync
async def test_the_setup_switches_keep_the_video_and_take_rts_cts_to_the_rig(tmp_path, monkeypatch):
    from labtool.tui.lab import lab_rig_spec

    app, _ = _app(tmp_path, monkeypatch)
    async with app.run_test(size=SIZE) as pilot:
        await at_step(pilot, "setup")
        rtscts = app.screen.query_one("#rtscts", Check)
        assert rtscts.disabled  # the simulated robot has no serial line
        app.screen.query_one("#record-video", Check).value = True
        await until(pilot, lambda: app.state.camera.record_video, "the switch to be taken")
        await _start(pilot)
        await tap(pilot, "space")
        await until(pilot, lambda: not app.state.run.active, "the robot to stop", timeout=20)
        await run_over(pilot)
        folder = app.state.run.folder
        app.state.robot.simulated, app.state.robot.port, app.state.robot.rtscts = False, "/dev/ttyUSB0", True
        app.state.camera.simulated, app.state.camera.source = False, "0"
        app.state.calibration.profile_path = tmp_path / "camera.json"
        spec = lab_rig_spec(app.state.robot, app.state.camera, app.state.calibration)
    data = load(folder)
    video = data.manifest["video"]
    assert video["file"] == "video.mkv" and video["frames"] > 0 and (folder / "video.mkv").stat().st_size > 0
    assert len((folder / "frames.csv").read_text().splitlines()) == video["frames"] + 1
    assert spec.rtscts and spec.baud == 38400 and spec.robot == "/dev/ttyUSB0"


@pytest.mark.timeout(30)
def test_the_palette_offers_every_action_by_name():
    titles = {title for title, *_ in PALETTE_ACTIONS}
    for wanted in ("Connect the robot", "Capture a board view", "Save the camera profile",
                   "Replay the chosen session", "Solve the floor pose"):
        assert wanted in titles
    from labtool.tui.screens.calibration import CalibrationScreen
    from labtool.tui.screens.sessions import SessionsScreen
    from labtool.tui.screens.setup import SetupScreen

    screens = {"setup": SetupScreen, "camera": CalibrationScreen, "sessions": SessionsScreen}
    for _, _, step, method, _ in PALETTE_ACTIONS:
        assert callable(getattr(screens[step], method)), method


@pytest.mark.timeout(60)
@sync
async def test_the_palette_exports_connects_and_captures(tmp_path, monkeypatch):
    app, _ = _app(tmp_path, monkeypatch)
    async with app.run_test(size=SIZE) as pilot:
        commands = {c.title: c for c in app.get_system_commands(app.screen)}
        for wanted in ("Export ROS YAML", "Export MATLAB .mat", "Connect the robot", "Capture a board view",
                       "Replay the chosen session", "Save the camera profile"):
            assert wanted in commands, sorted(commands)
        commands["Connect the robot"].callback()
        await until(pilot, lambda: app.state.firmware, "the robot's firmware")
        commands["Capture a board view"].callback()
        await until(pilot, lambda: len(app.state.calibration.views) == 1, "a board view")
        assert app.current_step == "camera"


# --------------------------------------------------------------------------- files and numbers


PROFILE_KINDS = ("image", "folder", "fifo", "missing")


@pytest.mark.timeout(60)
@sync
async def test_a_camera_profile_that_is_not_one_is_a_sentence_and_the_app_goes_on(tmp_path, monkeypatch):
    """Each of PROFILE_KINDS in the profile field, Load pressed: one sentence each, nothing loaded."""
    app, toasts = _app(tmp_path, monkeypatch)
    async with app.run_test(size=SIZE) as pilot:
        await pilot.press("2")
        await at_step(pilot, "camera")
        for kind in PROFILE_KINDS:
            bad = _bad_file(kind, tmp_path, f"camera-{kind}.json")
            await _type(pilot, "#profile-path", str(bad))
            before = len(toasts.failures())
            await pilot.click("#load-profile")
            await until(pilot, lambda b=before: len(toasts.failures()) > b, f"the sentence for {kind}")
            said = toasts.failures()[-1]
            assert said.startswith(str(bad)) and "\n" not in said, (kind, said)
            shown = app.screen.query_one("#floor-status", Static).render().plain.replace("\n", " ")
            assert said in shown, (kind, shown)
            assert app.is_running and app.state.calibration.camera is None


FOLDERS = (
    ("missing", "is not a folder of board images"),
    ("file", "is not a folder of board images"),
    ("empty", "no images in this folder"),
    ("fifo inside", "is a named pipe, not a image"),
    ("garbage inside", "not an image OpenCV can decode"),
)


@pytest.mark.timeout(60)
@sync
async def test_a_folder_of_board_images_that_is_not_one_is_a_sentence(tmp_path, monkeypatch):
    """Each of FOLDERS typed in the folder field, Enter pressed (which loads it): its sentence."""
    app, _ = _app(tmp_path, monkeypatch)
    async with app.run_test(size=SIZE) as pilot:
        await pilot.press("2")
        await at_step(pilot, "camera")
        for make, said in FOLDERS:
            folder = tmp_path / make.replace(" ", "-")
            if make == "file":
                folder.write_text("x")
            elif make != "missing":
                folder.mkdir()
                if make == "fifo inside":
                    os.mkfifo(folder / "view-000.png")
                elif make == "garbage inside":
                    (folder / "view-000.png").write_bytes(b"\x89PNG but not really")
            await _type(pilot, "#views-folder", str(folder), submit=True)
            status = app.screen.query_one("#intrinsics-status", Static)

            def shown(said: str = said, status: Static = status) -> bool:
                return said in status.render().plain.replace("\n", " ")

            await until(pilot, shown, f"'{said}' for {make}", timeout=20)
            await until(pilot, lambda: not app.screen._busy, "the worker to be free")
            assert app.is_running and not app.state.calibration.views


NUMBERS = {
    "camera": (  # Enter in these fields captures a view or solves the floor: they are read first
        ("#board-square", "nan", "the board's square 'nan': give its side in metres"),
        ("#board-square", "2", "the board's square '2': give its side in metres"),
        ("#board-size", "900x6", "the board size '900x6': at most 100 inner corners"),
        ("#floor-square", "-1", "the floor board's square '-1'"),
        ("#marker-height", "inf", "the LEDs' height 'inf': give it in millimetres"),
    ),
    "path": (  # these fields take only what can be part of a number: out of range, or empty
        ("#duration", "0.5", "the duration must be at least 1 s"),
        ("#speed", "", "the speed: '' is not a number"),
        ("#bound", "1e400", "the bound must be at most 10 m"),
        ("#seed", "-1", "the seed is a whole number from 0"),
    ),
}


@pytest.mark.timeout(120)
@pytest.mark.parametrize("step", NUMBERS)
@sync
async def test_a_number_out_of_range_or_not_a_number_is_a_sentence(tmp_path, monkeypatch, step):
    app, toasts = _app(tmp_path, monkeypatch)
    async with app.run_test(size=SIZE) as pilot:
        for k, (field, text, said) in enumerate(NUMBERS[step]):
            await _go(pilot, {"camera": "2", "path": "3"}[step], step)
            good = app.screen.query_one(field, Input).value
            before = len(toasts.failures())
            await _type(pilot, field, text, submit=True)
            if step == "camera":
                await until(pilot, lambda b=before: len(toasts.failures()) > b, f"the sentence for {field}")
                assert said in toasts.failures()[-1], (field, toasts.failures()[-1])
            else:  # the form says it at once
                verdict = app.screen.query_one("#path-verdict", Static)
                await until(pilot, lambda said=said, v=verdict: said in v.render().plain, f"'{said}' said")
            if step == "path" and k == 0:  # and starting the run says it again and starts nothing
                await _go(pilot, "4", "run")
                await tap(pilot, "s")
                await until(pilot, lambda b=before: len(toasts.failures()) > b, f"the refusal of {field}")
                assert app.state.run.status == "idle" and said in toasts.failures()[-1]
                await tap(pilot, "3")
                await at_step(pilot, step)
            await _type(pilot, field, good)  # back to a good value for the next field
        assert app.is_running and not (tmp_path / "sessions").exists()


PORTS = (
    ("fifo", "is a named pipe, not a serial port"),
    ("folder", "is a folder, not a serial port"),
    ("file", "is a file, not a serial port"),
    ("missing", "no such port"),
)


@pytest.mark.timeout(60)
@sync
async def test_a_typed_port_that_is_not_one_is_a_sentence(tmp_path, monkeypatch):
    """Each of PORTS typed as the robot's port, Enter pressed (which connects): its sentence."""
    app, toasts = _app(tmp_path, monkeypatch)
    async with app.run_test(size=SIZE) as pilot:
        await at_step(pilot, "setup")
        app.screen.query_one("#robot-serial", Radio).value = True
        await _port_field_open(pilot)
        for kind, said in PORTS:
            port = _bad_file(kind, tmp_path, f"tty-{kind}")
            before = len(toasts.failures())
            await _type(pilot, "#port", str(port), submit=True)
            await until(
                pilot, lambda b=before: len(toasts.failures()) > b, f"the sentence for {kind}", timeout=30
            )
            assert said in toasts.failures()[-1] and str(port) in toasts.failures()[-1], kind
            assert app.state.firmware is None and app.is_running


@pytest.mark.timeout(60)
@sync
async def test_the_pty_of_mock_robot_is_a_port_to_type(tmp_path, monkeypatch):
    server = subprocess.Popen(
        [sys.executable, "-m", "labtool", "mock-robot", "--pty"], stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL, text=True,
    )
    try:
        device = server.stdout.readline().strip()
        app, toasts = _app(tmp_path, monkeypatch)
        async with app.run_test(size=SIZE) as pilot:
            await at_step(pilot, "setup")
            app.screen.query_one("#robot-serial", Radio).value = True
            await _port_field_open(pilot)
            await _type(pilot, "#port", device, submit=True)
            await until(pilot, lambda: app.state.firmware or toasts.failures(), "the firmware", timeout=40)
            assert not toasts.failures()
            assert app.state.robot.port == device and app.state.robot.drive == "horizon"
            status = app.screen.query_one("#robot-status", Static).render().plain
            assert "the robot stops by itself if this computer dies" in status
    finally:
        server.terminate()
        server.wait(timeout=10)


# --------------------------------------------------------------------------- words and what they say


@pytest.mark.timeout(60)
@sync
async def test_a_refused_path_names_the_fields_not_the_command_line_options(tmp_path, monkeypatch):
    app, _ = _app(tmp_path, monkeypatch)
    async with app.run_test(size=SIZE) as pilot:
        await pilot.press("3")
        await at_step(pilot, "path")
        app.screen.query_one("#kind").value = "square"
        await _type(pilot, "#side", "1.5", submit=True)
        # The state holds the refusal before the screen draws it: wait for the words.
        await until(pilot, lambda: "the radius, side or bound of step 3" in screen_text(app), "the refusal")
        assert "--radius" not in screen_text(app)
        # A path far outside the view is drawn along its edge, never a crash of the plot.
        await _type(pilot, "#speed", "1.5", submit=True)
        await until(pilot, lambda: "lower the speed (step 3)" in screen_text(app), "the refusal")
        assert app.is_running


@pytest.mark.timeout(90)
@sync
async def test_a_deliberate_stop_says_stopped_and_the_empty_fig10_says_why(tmp_path, monkeypatch):
    """Also: a binary file loaded as the camera profile mid-run is a sentence, and the robot drives on."""
    app, toasts = _app(tmp_path, monkeypatch)
    bad = _bad_file("image", tmp_path, "x")
    async with app.run_test(size=SIZE) as pilot:
        await _start(pilot)  # the default path: still driving when stopped, the validation never reached
        await tap(pilot, "2")
        await at_step(pilot, "camera")
        await _type(pilot, "#profile-path", str(bad), submit=True)  # Enter: load the profile named
        await until(pilot, lambda: toasts.failures(), "the sentence")
        assert "not UTF-8 text" in toasts.failures()[-1] and app.state.run.active  # the robot drives on
        toasts.clear()
        await tap(pilot, "escape")
        await until(pilot, lambda: app.focused is None, "the field left")
        await tap(pilot, "4")
        await at_step(pilot, "run")
        # 40 pose increments (2 s) are the least the estimators take; 5 s leave a margin.
        await until(pilot, lambda: app.state.run.progress.t > 5, "5 s of identification", timeout=40)
        await tap(pilot, "space")
        await until(pilot, lambda: not app.state.run.active, "the stop", timeout=20)
        await run_over(pilot)
        assert ("stopped", "stopped by the operator; the session is saved", "information") in toasts
        assert not toasts.failures()  # a stop asked for is no failure
        await pilot.press("5")
        await at_step(pilot, "results")
        assert app.state.results and app.state.results["methods"], "a stopped run is still estimated"
        assert "no validation: the run stopped before it" in screen_text(app)


@pytest.mark.timeout(120)
@sync
async def test_the_simulated_camera_calibration_says_it_is_a_rehearsal_and_can_be_tracked_with(
    tmp_path, monkeypatch
):
    app, _ = _app(tmp_path, monkeypatch)
    profile = tmp_path / "camera.json"
    async with app.run_test(size=SIZE) as pilot:
        await pilot.press("2")
        await at_step(pilot, "camera")
        work = app.state.calibration
        for k in range(4):  # keys that start a worker are tapped, and what they do waited for
            await tap(pilot, "c")
            await until(pilot, lambda k=k: len(work.views) == k + 1 and not app.screen._busy, f"view {k + 1}")
        await tap(pilot, "f")
        await until(pilot, lambda: work.floor is not None and not app.screen._busy, "the floor pose")
        floor_status = app.screen.query_one("#floor-status", Static)
        assert "exact model: this is a rehearsal" in floor_status.render().plain.replace("\n", " ")
        await _type(pilot, "#profile-path", str(profile), submit=True)  # Enter, no such file: save it
        await until(pilot, profile.exists, "the saved profile")
        app.screen.query_one("#use-on-sim", Check).value = True
        await until(pilot, lambda: f"simulated runs track with {profile}" in floor_status.render().plain,
                    "the note")
        await _plan(pilot, "5", "0")
        await pilot.press("4")
        await at_step(pilot, "run")
        await tap(pilot, "s")
        await until(pilot, lambda: app.state.run.status == "complete", "the run", timeout=60)
        await run_over(pilot)
        folder = app.state.run.folder
    manifest = json.loads((folder / "session.json").read_text())
    assert manifest["camera"]["calibration"] == str(profile)


@pytest.mark.timeout(90)
@sync
async def test_an_operator_phase_shows_its_keys_and_the_time_driven(tmp_path, monkeypatch):
    app, _ = _app(tmp_path, monkeypatch)
    async with app.run_test(size=SIZE) as pilot:
        await pilot.press("3")
        await at_step(pilot, "path")
        app.screen.query_one("#kind").value = "operator"
        await _type(pilot, "#validation", "0")
        await until(
            pilot, lambda: app.state.path.kind == "operator" and app.state.path_ok, "the operator path"
        )
        await pilot.press("4")
        await at_step(pilot, "run")
        assert "speed" not in screen_text(app).splitlines()[-1]  # no driving keys before the run
        await _start(pilot)
        await tap(pilot, "up")
        await until(pilot, lambda: app.state.run.progress.t > 2.0, "two seconds of driving", timeout=30)
        await until(pilot, lambda: "driven by hand" in screen_text(app), "the run's status line")
        footer = screen_text(app).splitlines()[-1].replace(" ", "")
        assert "↑↓speed" in footer and "←→turn" in footer and "eEndphase" in footer
        assert "identification 0%" not in screen_text(app)
        await tap(pilot, "e")
        await until(pilot, lambda: not app.state.run.active, "the end of the phase", timeout=30)
        await run_over(pilot)


@pytest.mark.timeout(60)
@sync
async def test_the_run_plots_are_redrawn_once_a_second_while_the_run_goes_on(tmp_path, monkeypatch):
    """The status line follows every batch; the plots (50 ms a render) once a second, and at once
    whenever the run is not going on (ended, stopped, idle)."""
    from labtool.tui.screens.run import PLOT_PERIOD

    app, _ = _app(tmp_path, monkeypatch)
    async with app.run_test(size=SIZE) as pilot:
        await _go(pilot, "4", "run")
        screen = app.screen
        start = time.monotonic() + 100.0  # the clock the screen drew its first plots by, moved on
        now = [start]
        drawn: list[float] = []
        draw = screen._draw_plots
        screen._clock = lambda: now[0]
        screen._draw_plots = lambda: (drawn.append(now[0]), draw())
        app.state.run.status = "recording"  # as the app sets it once the engine has started
        for dt in (0.0, 0.3, 0.6, PLOT_PERIOD, 1.2, 2.5):
            now[0] = start + dt
            screen.refresh_view()
        assert [t - start for t in drawn] == [0.0, PLOT_PERIOD, 2.5]
        app.state.run.status = "aborted"  # the end is drawn at once, however soon after the last
        now[0] = start + 2.6
        screen.refresh_view()
        assert drawn[-1] == start + 2.6
        assert "aborted" in screen.query_one("#run-status", Static).render().plain


@pytest.mark.timeout(60)
@sync
async def test_a_preview_of_an_older_form_does_not_overwrite_a_newer_refusal(tmp_path, monkeypatch):
    """A good form is being planned when a bad number is typed: the bad number's sentence stays, and
    the path is not marked ok, whenever the older preview comes back."""
    app, _ = _app(tmp_path, monkeypatch)
    async with app.run_test(size=SIZE) as pilot:
        await _go(pilot, "3", "path")
        screen = app.screen
        await until(pilot, lambda: app.state.path_ok, "the default path planned")
        screen.query_one("#duration", Input).value = "30"
        screen._plan()  # the good form: its preview is planned on a worker thread
        screen.query_one("#speed", Input).value = ""
        screen._plan()  # read again at once, before that preview can come back
        planned = lambda: all(w.is_finished for w in app.workers if w.group == "path")  # noqa: E731
        await until(pilot, planned, "the older preview")
        await pilot.pause()
        await pilot.pause()
        verdict = screen.query_one("#path-verdict", Static).render().plain
        assert "the speed: '' is not a number" in verdict
        assert not app.state.path_ok


@sync
async def test_a_key_that_arrives_while_the_app_closes_is_dropped(tmp_path, monkeypatch):
    """Keys typed while the app closes (after `q`, `y`) come in when its screens are gone: they
    must not end it in a ScreenStackError (seen when a tapped key was still bubbling at the end)."""
    from textual import events

    app, _ = _app(tmp_path, monkeypatch)
    async with app.run_test(size=SIZE) as pilot:
        await at_step(pilot, "setup")
    for key in ("enter", "q", "space", "4"):
        await app.on_event(events.Key(key, None))  # no screen on the stack any more


@pytest.mark.timeout(60)
@sync
async def test_connect_takes_the_port_the_field_shows_before_its_change_is_taken_in(tmp_path, monkeypatch):
    """Enter (or Connect) can come before the field's last Changed message is handled: the connect
    must still use what the field shows, not the port typed before it (seen under load)."""
    app, toasts = _app(tmp_path, monkeypatch)
    fifo, folder = _bad_file("fifo", tmp_path, "tty-a"), _bad_file("folder", tmp_path, "tty-b")
    async with app.run_test(size=SIZE) as pilot:
        await at_step(pilot, "setup")
        app.screen.query_one("#robot-serial", Radio).value = True
        await _port_field_open(pilot)
        field = app.screen.query_one("#port", Input)
        field.value = str(fifo)
        await until(pilot, lambda: app.state.robot.port == str(fifo), "the first port taken in")
        field.value = str(folder)
        app.screen.action_connect()  # in the same turn: the Changed for the folder is still queued
        await until(pilot, lambda: toasts.failures(), "the sentence")
        said = toasts.failures()[-1]
        assert "is a folder, not a serial port" in said and str(folder) in said
        for _ in range(3):  # the message has gone wherever it goes: one notification, not two
            await pilot.pause()
        assert len(toasts.failures()) == 1, toasts.failures()


@pytest.mark.timeout(60)
@sync
async def test_the_path_step_flags_an_identification_too_short_to_show_slip(tmp_path, monkeypatch):
    """Under a minute of identification the residuals cannot show wheel slip: a line under the preview
    says so, with labtool plan's reason; at a minute and more it is gone."""
    app, _ = _app(tmp_path, monkeypatch)
    async with app.run_test(size=SIZE) as pilot:
        await _go(pilot, "3", "path")
        screen = app.screen
        verdict = lambda: screen.query_one("#path-verdict", Static).render().plain  # noqa: E731
        await until(pilot, lambda: "predicted σ" in verdict(), "the default path planned")
        assert "slip" not in verdict() and "marker fitted" in verdict()  # 100 s of a generic path
        screen.query_one("#duration", Input).value = "30"
        screen._plan()
        await until(pilot, lambda: "too short" in verdict(), "the short path flagged")
        line = verdict().splitlines()[-1]
        assert line.startswith("warning: 30 s of camera poses is too short")
        assert "show wheel slip" in line and "drive a minute or more" in line
        screen.query_one("#duration", Input).value = "60"
        screen._plan()
        await until(pilot, lambda: "too short" not in verdict() and "predicted σ" in verdict(), "a minute")
