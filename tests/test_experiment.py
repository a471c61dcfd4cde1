"""The capture engine end to end: the real driver and tracker against the simulated robot and camera."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from labtool.capture.engine import Experiment, RunConfig
from labtool.capture.rig import open_rig
from labtool.estimation import estimate_session
from labtool.kinematics.params import Params
from labtool.kinematics.profiles import load_profile
from labtool.planning.arena import Arena
from labtool.planning.choice import PhasePlan, phase_plans
from labtool.planning.paths import make_path
from labtool.session.events import Progress
from labtool.session.reader import load
from labtool.session.writer import Writer

PROFILE = load_profile("khepera2")
SMALL = (640, 480)


def _writer(rig, folder: Path) -> Writer:
    robot = {
        "model": "khepera2",
        "ticks_per_rev": 600,
        "nominal": PROFILE.nominal.as_dict(),
        **rig.robot_info,
    }
    w = Writer(
        folder, robot=robot, manifest={"simulation": rig.simulation_manifest(), "camera": rig.camera_info}
    )
    w.write_camera(rig.camera.to_dict())
    return w


def _run(tmp_path, plans, *, true=None, config=None, subscribe=None, realtime=False, seed=1):
    rig = open_rig("mock", "sim", PROFILE, seed=seed, true=true, image_size=SMALL, realtime=realtime)
    try:
        cfg = config or RunConfig(phases=plans, arena=rig.arena)
        exp = Experiment(
            rig.robot, rig.feed, _writer(rig, tmp_path / "s"), cfg, clock=rig.clock, profile=PROFILE
        )
        if subscribe:
            exp.subscribe(subscribe(exp, rig))
        outcome = exp.run()
        rig.t_start = exp.t_start
    finally:
        rig.close()
    return outcome, rig


def _nonzero_speed_commands(rig) -> list[str]:
    return [c for c in rig.sim.robot.received() if c.startswith("D,") and c != "D,0,0"]


@pytest.mark.timeout(120)
def test_scripted_fast_run_records_a_valid_session(tmp_path):
    plans = phase_plans(
        PROFILE,
        path="generic",
        duration=20.0,
        validation_path="figure8",
        validation=12.0,
        seed=2,
        shape={"bound": 0.3, "radius": 0.1},
    )
    started = time.perf_counter()
    outcome, rig = _run(tmp_path, plans)
    wall = time.perf_counter() - started
    assert outcome.status == "complete" and outcome.exit_code == 0, outcome.reason
    data = load(outcome.folder)
    assert data.status == "complete"
    assert data.phase_names == ("identification", "validation")
    assert data.phase("identification").info["drive"] == "closed-loop"
    assert data.truth == rig.sim.truth
    assert np.mean(data.poses.is_ok) > 0.98
    assert data.camera is not None and data.camera["format"] == "labtool-camera"
    # Encoders at the robot period, poses at the camera rate.
    assert np.median(np.diff(data.encoders.t)) == pytest.approx(0.06, abs=0.005)
    assert np.median(np.diff(data.poses.t)) == pytest.approx(0.05, abs=0.002)
    # The camera saw what the world did: tracked poses against the simulator's truth.
    t, x, y, _ = data.poses.ok()
    world_t = t[-20:] + rig.t_start
    truth = np.array([rig.sim.world.pose_at(tt) for tt in world_t])
    assert np.nanmax(np.hypot(truth[:, 0] - x[-20:], truth[:, 1] - y[-20:])) < 0.002
    # The robot was stopped at the end, and it is the last thing it was told.
    assert rig.sim.robot.received()[-1] == "D,0,0"
    assert data.commands.left[-1] == 0 and data.commands.right[-1] == 0
    assert any(e["kind"] == "robot_stop" for e in data.events)
    assert wall < 60  # fast mode: faster than the 35 s it simulates
    # What the run is for: estimates near the simulator's truth, and odometry that validates.
    # The rendered camera is ~0.05 mm precise, so the statistical std is ~30 ppm; 60 ms encoder
    # sampling of accelerating wheels limits any method to ~0.02 % (measured here with the true
    # poses in place of the tracked ones: -100 ppm on the wheelbase), so that is added.
    results = estimate_session(data).to_json()
    ml = results["methods"]["ml"]
    for name in ("r_right", "r_left", "wheelbase"):
        truth = getattr(data.truth, name)
        assert abs(ml[name] - truth) < 3 * ml["std"][name] + 2e-4 * truth, name
    val = results["validation"]
    assert val["ml"]["pos_max"] * 10 < val["nominal"]["pos_max"]


def test_operator_stop_stops_the_robot_and_aborts_with_the_reason(tmp_path):
    plans = [phase_plans(PROFILE, path="circle", duration=30.0, validation=0.0, shape={"radius": 0.1})[0]]

    def stopper(exp, rig):
        def on(event):
            if isinstance(event, Progress) and event.phase == "identification" and event.phase_fraction > 0.2:
                exp.request_stop("stopped by the operator (test)")

        return on

    outcome, rig = _run(tmp_path, plans, subscribe=stopper)
    assert outcome.status == "aborted" and outcome.exit_code == 130
    data = load(outcome.folder)
    assert data.status == "aborted" and data.manifest["reason"] == "stopped by the operator (test)"
    assert rig.sim.robot.received()[-1] == "D,0,0"
    rig.clock.sleep(1.0)  # a second later (simulated), the wheels have stopped
    assert rig.sim.robot.truth().wheel_speeds == pytest.approx((0.0, 0.0), abs=1e-6)


def test_marker_lost_stops_the_run(tmp_path):
    plans = [phase_plans(PROFILE, path="circle", duration=30.0, validation=0.0, shape={"radius": 0.1})[0]]

    def cover_leds(exp, rig):
        cam = rig.sim.camera
        original = cam.render

        def hidden(pose, **kw):
            return original(pose, hide=("front", "back")) if cam.clock.now() > 8.0 else original(pose, **kw)

        cam.render = hidden
        return lambda event: None

    outcome, rig = _run(tmp_path, plans, subscribe=cover_leds)
    assert outcome.status == "aborted" and outcome.exit_code == 4
    assert "marker was lost" in outcome.reason
    data = load(outcome.folder)
    assert (data.poses.status == "missing").sum() > 10
    assert rig.sim.robot.received()[-1] == "D,0,0"


def test_robot_leaving_the_arena_is_stopped(tmp_path):
    # The plan fits the arena with nominal parameters; the true robot, 15 % off, drifts out open-loop.
    schedule = make_path("circle", 40.0, PROFILE, radius=0.2)
    rig_arena = Arena.rectangle(-0.32, 0.32, -0.12, 0.5)
    cfg = RunConfig(
        phases=[PhasePlan("identification", schedule, follow=False)], arena=rig_arena, arena_margin=0.0
    )
    outcome, rig = _run(tmp_path, None, true=Params(0.0070, 0.0085, 0.053), config=cfg)
    assert outcome.status == "aborted"
    assert "left the camera's view" in outcome.reason
    assert rig.sim.robot.received()[-1] == "D,0,0"


def test_path_that_would_leave_the_arena_is_refused_before_the_robot_moves(tmp_path):
    plans = [phase_plans(PROFILE, path="square", duration=30.0, validation=0.0, shape={"side": 1.5})[0]]
    outcome, rig = _run(tmp_path, plans)
    assert outcome.status == "aborted" and outcome.exit_code == 2
    assert "would leave the camera's view" in outcome.reason
    assert _nonzero_speed_commands(rig) == []  # it never moved
    data = load(outcome.folder)
    assert data.manifest["reason"] == outcome.reason
    assert data.phase_names == ("setup",)  # what was recorded at rest is kept


def test_robot_link_failure_aborts_with_exit_3(tmp_path):
    plans = [phase_plans(PROFILE, path="circle", duration=30.0, validation=0.0, shape={"radius": 0.1})[0]]

    def unplug(exp, rig):
        done = []

        def on(event):
            if isinstance(event, Progress) and event.phase_fraction > 0.1 and not done:
                done.append(1)
                rig.sim.robot.inject("disconnect", duration=60.0)

        return on

    outcome, _ = _run(tmp_path, plans, subscribe=unplug)
    assert outcome.status == "aborted" and outcome.exit_code == 3
    data = load(outcome.folder)
    assert data.status == "aborted" and data.manifest["reason"]


@pytest.mark.timeout(60)
def test_short_realtime_run_over_a_pseudo_terminal(tmp_path):
    plans = [phase_plans(PROFILE, path="circle", duration=3.0, validation=0.0, shape={"radius": 0.1})[0]]
    started = time.monotonic()
    outcome, rig = _run(tmp_path, plans, realtime=True)
    assert outcome.status == "complete", outcome.reason
    assert time.monotonic() - started > 3.0  # real time
    assert rig.robot_info["port"].startswith("/dev/")
    data = load(outcome.folder)
    assert np.median(np.diff(data.encoders.t)) == pytest.approx(0.06, abs=0.01)
    assert np.median(data.encoders.rtt) < 0.02  # ~8 ms at 38400 baud; the tail depends on the load


def _labtool(*args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "labtool", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **kw,
    )


def _driving_subprocess(folder: Path) -> subprocess.Popen:
    """`labtool run` in real time over a pty, once it has started to drive."""
    proc = _labtool("run", "--realtime", "--path", "circle", "--radius", "0.1", "--duration", "60",
                    "--validation", "0", "--image-size", "640x480", "--out", str(folder))  # fmt: skip
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and not (folder / "commands.csv").exists():
        time.sleep(0.1)
    return proc


@pytest.mark.timeout(90)
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT])
def test_signals_stop_the_robot_and_finalise_the_session(tmp_path, sig):
    folder = tmp_path / "sig"
    proc = _driving_subprocess(folder)
    time.sleep(2.0)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err
    data = load(folder)
    assert data.status == "aborted"
    assert data.manifest["reason"] == f"stopped by {sig.name}"
    assert any(e["kind"] == "robot_stop" for e in data.events)
    assert (data.commands.left[-1], data.commands.right[-1]) == (0, 0)
    assert "Traceback" not in err


@pytest.mark.timeout(90)
def test_sigkill_mid_run_leaves_a_loadable_session(tmp_path):
    folder = tmp_path / "killed"
    proc = _driving_subprocess(folder)
    time.sleep(2.5)
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=30)
    data = load(folder)
    assert data.status == "interrupted"
    assert len(data.encoders) > 10 and data.phase("identification").t1 > 1.0


@pytest.mark.parametrize("drive", ["speed", "horizon"])
def test_what_each_drive_mode_guarantees_when_the_host_dies(tmp_path, drive):
    """A host that dies sends nothing more: with position targets the robot stops by itself."""
    plans = [phase_plans(PROFILE, path="circle", duration=30.0, validation=0.0, shape={"radius": 0.1})[0]]

    def die(exp, rig):
        rig.robot.stop = lambda: None  # from now on nothing reaches the robot, as after a kill -9

        def on(event):
            if isinstance(event, Progress) and event.phase_fraction > 0.3:
                raise KeyboardInterrupt

        return on

    rig = open_rig("mock", "sim", PROFILE, seed=1, image_size=SMALL)
    try:
        cfg = RunConfig(phases=plans, arena=rig.arena, drive=drive, horizon=0.5)
        exp = Experiment(
            rig.robot, rig.feed, _writer(rig, tmp_path / "s"), cfg, clock=rig.clock, profile=PROFILE
        )
        exp.subscribe(die(exp, rig))
        outcome = exp.run()
        assert outcome.status == "aborted"
        if drive == "horizon":
            assert any(c.startswith("C,") for c in rig.sim.robot.received())
            assert any(c.startswith("J,") for c in rig.sim.robot.received())
        rig.clock.sleep(1.0)  # one second after the last command
        speeds = rig.sim.robot.truth().wheel_speeds
    finally:
        rig.close()
    if drive == "horizon":
        assert speeds == pytest.approx((0.0, 0.0), abs=1e-6)  # stopped within the horizon
    else:
        assert min(abs(s) for s in speeds) > 1.0  # still driving: speed mode relies on the host


def test_a_simulated_run_tracks_through_the_calibration_it_is_given(tmp_path, capsys):
    """With --calibration, the simulated lab maps pixels as a lab would: a camera placed 1 % too
    high in the calibration makes every length, and so both radii, 1 % too large."""
    import json

    from labtool.capture.rig import camera_model_of, sim_pinhole
    from labtool.cli import main

    true_model = camera_model_of(sim_pinhole(SMALL), 0.035)
    d = true_model.to_dict()
    centre = true_model.camera_centre()
    raised = centre + np.array([0.0, 0.0, 0.01 * (centre[2] - 0.035)])
    d["t"] = (-(np.asarray(d["R"]) @ raised)).tolist()
    wrong = tmp_path / "camera.json"
    wrong.write_text(json.dumps(d))
    args = ["run", "--duration", "25", "--validation", "0", "--image-size", "640x480", "--json"]
    assert main([*args, "--out", str(tmp_path / "wrong"), "--calibration", str(wrong)]) == 0
    ml = json.loads(capsys.readouterr().out)["methods"]["ml"]
    assert ml["r_right"] / 0.00795 == pytest.approx(1.01, abs=0.002)
    assert ml["r_left"] / 0.00803 == pytest.approx(1.01, abs=0.002)
    assert load(tmp_path / "wrong").camera["t"] == pytest.approx(d["t"])  # the calibration in use is kept
    # A calibration made for another image size is refused before anything moves.
    assert (
        main(
            [
                *args[:-1],
                "--image-size",
                "1024x768",
                "--out",
                str(tmp_path / "x"),
                "--calibration",
                str(wrong),
            ]
        )
        == 2
    )
    assert "640x480 images" in capsys.readouterr().err
