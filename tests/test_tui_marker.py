"""The marker in the app's setup step: typed as measured, used by the run's tracker, saved with the
robot profile; and `labtool tui --profile` (issue 12)."""

from __future__ import annotations

import math

import pytest
from textual.widgets import Input, Static
from tui_pilot import sync, until

from labtool.cli import main
from labtool.kinematics.profiles import load_profile
from labtool.tui.app import LabtoolApp
from labtool.tui.lab import lab_rig_spec

SIZE = (110, 40)


async def _set(pilot, selector: str, text: str) -> None:
    field = pilot.app.screen.query_one(selector, Input)
    field.value = text
    await pilot.pause()


@pytest.mark.timeout(60)
@sync
async def test_the_marker_typed_in_setup_reaches_the_rig_and_the_saved_profile(tmp_path, monkeypatch):
    monkeypatch.setattr("labtool.tui.lab.list_serial_ports", lambda: [])
    app = LabtoolApp(sessions_root=tmp_path / "sessions", profile=load_profile("khepera2"))
    async with app.run_test(size=SIZE) as pilot:
        screen = app.screen
        # From the profile: the Khepera's marker over the axle.
        assert screen.query_one("#marker-sep", Input).value == "40"
        await _set(pilot, "#marker-forward", "8")
        await _set(pilot, "#marker-left", "-2.5")
        await _set(pilot, "#marker-yaw", "2")
        mount = app.state.robot.marker
        assert mount is not None and (mount.forward, mount.left) == (0.008, -0.0025)
        assert mount.yaw == pytest.approx(math.radians(2))
        rig = lab_rig_spec(app.state.robot, app.state.camera, app.state.calibration)
        assert rig.marker == mount  # what the run's tracker is told
        # A value that is no marker: one sentence, the last good marker kept.
        await _set(pilot, "#marker-forward", "800")
        status = screen.query_one("#marker-status", Static)
        assert "within 0.5 m of the axle" in str(status.render()) and status.has_class("-error")
        assert app.state.robot.marker == mount
        await _set(pilot, "#marker-forward", "8")
        # Saved with the profile: the file `labtool run --profile` reads.
        path = tmp_path / "mine.toml"
        await _set(pilot, "#robot-profile-path", str(path))
        screen.query_one("#save-robot-profile").press()
        await until(pilot, path.exists, "the saved robot profile")
        saved = load_profile(str(path))
        assert saved.marker == mount and saved.ticks_per_rev == 600 and saved.model == "khepera2"
        assert "saved" in str(screen.query_one("#marker-status", Static).render())


@pytest.mark.timeout(60)
@sync
async def test_the_app_takes_a_profile_and_shows_its_marker(tmp_path, monkeypatch):
    monkeypatch.setattr("labtool.tui.lab.list_serial_ports", lambda: [])
    app = LabtoolApp(sessions_root=tmp_path / "sessions", profile=load_profile("turtlebot3_burger"))
    async with app.run_test(size=SIZE):
        assert app.screen.query_one("#marker-sep", Input).value == "80"
        assert app.screen.query_one("#robot-profile-path", Input).value == "turtlebot3_burger.toml"


def test_labtool_tui_with_a_profile_that_is_not_one_is_a_sentence(tmp_path, capsys):
    rc = main(["tui", "--profile", str(tmp_path / "nosuch.toml")])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "does not exist" in err


@pytest.mark.timeout(60)
@sync
async def test_a_tag_typed_in_setup_is_the_marker_the_rig_tracks_and_the_profile_keeps(tmp_path, monkeypatch):
    monkeypatch.setattr("labtool.tui.lab.list_serial_ports", lambda: [])
    app = LabtoolApp(sessions_root=tmp_path / "sessions", profile=load_profile("khepera2"))
    async with app.run_test(size=SIZE) as pilot:
        screen = app.screen
        assert screen.query_one("#marker-tag", Input).value == ""  # the profile's LEDs
        await _set(pilot, "#marker-forward", "-5")
        await _set(pilot, "#marker-tag", "DICT_APRILTAG_36h11:12:0.04")
        mount = app.state.robot.marker
        assert mount is not None and mount.tag is not None
        assert (mount.tag.dictionary, mount.tag.id, mount.tag.size, mount.forward) == (
            "DICT_APRILTAG_36h11", 12, 0.04, -0.005
        )
        status = screen.query_one("#marker-status", Static)
        assert "tag 12 of DICT_APRILTAG_36h11, 40 mm" in str(status.render())
        assert lab_rig_spec(app.state.robot, app.state.camera, app.state.calibration).marker == mount
        # A tag that is none: one sentence, the last good marker kept.
        await _set(pilot, "#marker-tag", "DICT_APRILTAG_36h11:999:0.04")
        assert "has ids 0 to 586" in str(status.render()) and status.has_class("-error")
        assert app.state.robot.marker == mount
        await _set(pilot, "#marker-tag", "DICT_APRILTAG_36h11:12:0.04")
        path = tmp_path / "tagged.toml"
        await _set(pilot, "#robot-profile-path", str(path))
        screen.query_one("#save-robot-profile").press()
        await until(pilot, path.exists, "the saved robot profile")
        assert load_profile(str(path)).marker == mount
        # Emptied, the field is the LEDs again.
        await _set(pilot, "#marker-tag", "")
        assert app.state.robot.marker is not None and app.state.robot.marker.tag is None
