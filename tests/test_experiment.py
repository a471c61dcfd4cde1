"""The capture engine end to end: the real driver and tracker against the simulated robot and camera.

Every run here goes through the run facade (`labtool.capture.run`), as `labtool run` and the app
do. Wall-clock figures (fast mode faster than real time, the pty round trip) are in bench/run.py.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from full_disk import InjectedDisk, can_mount_tmpfs, mount_and_run, run_until_full

from labtool.capture.engine import RunOptions
from labtool.capture.rig import RigSpec
from labtool.capture.run import LabRun, RunRequest
from labtool.errors import RobotFailure
from labtool.estimation import estimate_session
from labtool.kinematics.params import Params
from labtool.kinematics.profiles import load_profile
from labtool.planning.arena import Arena
from labtool.planning.choice import PhasePlan, phase_plans
from labtool.planning.paths import make_path
from labtool.session.events import Progress
from labtool.session.reader import load
from labtool.session.writer import RESERVE_FILE

PROFILE = load_profile("khepera2")
SMALL = (640, 480)


def _request(tmp_path, plans, *, true=None, realtime=False, seed=1, fault_rate=0.0, **kw) -> RunRequest:
    rig = RigSpec(seed=seed, true=true, image_size=SMALL, realtime=realtime, fault_rate=fault_rate)
    return RunRequest(plans=plans, profile=PROFILE, rig=rig, component="test", out=tmp_path / "s", **kw)


def _run(tmp_path, plans, *, subscribe=None, **kw):
    """One run; returns the outcome and the LabRun (its rig is closed, its simulator still readable)."""
    with LabRun(_request(tmp_path, plans, **kw)) as lab:
        if subscribe:
            lab.subscribe(subscribe(lab.experiment, lab.rig))
        outcome = lab.run()
    return outcome, lab


def _circle(duration: float = 7.9) -> list[PhasePlan]:
    """Laps of a 10 cm circle (7.9 s each, the duration rounded to whole laps): long enough for a test
    to stop, fail or unplug the run while the robot drives, and to see the run go on when nothing does."""
    return [phase_plans(PROFILE, path="circle", duration=duration, validation=0.0, shape={"radius": 0.1})[0]]


def _short(duration: float = 2.0) -> list[PhasePlan]:
    """A 2 s generic path (not a closed one, so not rounded up to a lap): for a run that only has to end."""
    return [phase_plans(PROFILE, path="generic", duration=duration, validation=0.0, shape={"bound": 0.3})[0]]


def _nonzero_speed_commands(lab) -> list[str]:
    return [c for c in lab.rig.sim.robot.received() if c.startswith("D,") and c != "D,0,0"]


def _assert_stopped(lab, data) -> None:
    """D,0,0 was the last thing on the wire, the wheels are still a second later, and the session says so."""
    sim = lab.rig.sim
    assert sim.robot.received()[-1] == "D,0,0"
    lab.rig.clock.sleep(1.0)  # a second later (simulated), the wheels have stopped
    assert sim.robot.truth().wheel_speeds == pytest.approx((0.0, 0.0), abs=1e-6)
    assert (data.commands.left[-1], data.commands.right[-1]) == (0, 0)
    assert any(e["kind"] == "robot_stop" for e in data.events)


def _after(fraction: float, action):
    """A subscriber that calls `action()` once, at the first Progress past `fraction` of a phase."""
    done = []

    def on(event):
        if isinstance(event, Progress) and event.phase_fraction > fraction and not done:
            done.append(1)
            action()

    return on


@pytest.mark.timeout(120)
def test_scripted_fast_run_records_a_valid_session(tmp_path):
    plans = phase_plans(
        PROFILE,
        path="generic",
        duration=12.0,
        validation_path="figure8",
        validation=6.0,
        seed=2,
        shape={"bound": 0.3, "radius": 0.07},  # one 11 s figure of eight
    )
    outcome, lab = _run(tmp_path, plans)
    assert outcome.status == "complete" and outcome.exit_code == 0, outcome.reason
    data = load(outcome.folder)
    assert data.status == "complete"
    assert data.phase_names == ("identification", "validation")
    assert data.phase("identification").info == {"drive": "closed-loop", "command_mode": "speed"}
    assert data.truth == lab.rig.sim.truth
    assert np.mean(data.poses.is_ok) > 0.98
    assert data.poses.pixels is not None and np.isfinite(data.poses.pixels[data.poses.is_ok]).all()
    assert data.camera is not None and data.camera["format"] == "labtool-camera"
    # The manifest the start carried: the robot with its firmware, the camera, who wrote it.
    m = data.manifest
    assert m["robot"]["firmware"].startswith("K-Team Khepera II") and m["robot"]["ticks_per_rev"] == 600
    assert m["camera"]["source"] == "sim" and m["software"] == {"name": "labtool", "component": "test"}
    assert m["summary"] == {"link": {"faults": 0, "retries": 0, "resyncs": 0}}
    kinds = [e["kind"] for e in data.events]
    assert kinds[0] == "run_start" and data.events[0]["drive"] == "speed"
    assert kinds.count("phase_start") == 2 and kinds.count("phase_end") == 2 and kinds[-1] == "robot_stop"
    # Encoders at the robot period, poses at the camera rate (of the simulated clock).
    assert np.median(np.diff(data.encoders.t)) == pytest.approx(0.06, abs=0.005)
    assert np.median(np.diff(data.poses.t)) == pytest.approx(0.05, abs=0.002)
    # The camera saw what the world did: tracked poses against the simulator's truth.
    t, x, y, _ = data.poses.ok()
    world_t = t[-20:] + lab.experiment.t_start
    truth = np.array([lab.rig.sim.world.pose_at(tt) for tt in world_t])
    assert np.nanmax(np.hypot(truth[:, 0] - x[-20:], truth[:, 1] - y[-20:])) < 0.002
    # The robot was stopped at the end, and it is the last thing it was told.
    _assert_stopped(lab, data)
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
    def stopper(exp, rig):
        return _after(0.2, lambda: exp.request_stop("stopped by the operator (test)"))

    outcome, lab = _run(tmp_path, _circle(), subscribe=stopper)
    assert outcome.status == "aborted" and outcome.exit_code == 130
    data = load(outcome.folder)
    assert data.status == "aborted" and data.manifest["reason"] == "stopped by the operator (test)"
    _assert_stopped(lab, data)


def test_marker_lost_stops_the_run(tmp_path):
    def cover_leds(exp, rig):
        cam = rig.sim.camera
        original = cam.render

        def hidden(pose, **kw):
            return original(pose, hide=("front", "back")) if cam.clock.now() > 3.0 else original(pose, **kw)

        cam.render = hidden
        return lambda event: None

    outcome, lab = _run(tmp_path, _circle(), subscribe=cover_leds)
    assert outcome.status == "aborted" and outcome.exit_code == 4
    assert "marker was lost" in outcome.reason
    data = load(outcome.folder)
    assert (data.poses.status == "missing").sum() > 10
    _assert_stopped(lab, data)


def test_robot_leaving_the_arena_is_stopped(tmp_path):
    # The plan fits the arena with nominal parameters; the true robot, 15 % off, drifts out open-loop.
    schedule = make_path("circle", 40.0, PROFILE, radius=0.2)
    outcome, lab = _run(
        tmp_path,
        [PhasePlan("identification", schedule, follow=False)],
        true=Params(0.0070, 0.0085, 0.053),
        arena=Arena.rectangle(-0.32, 0.32, -0.12, 0.5),
        options=RunOptions(arena_margin=0.0),
    )
    assert outcome.status == "aborted"
    assert "left the camera's view" in outcome.reason
    _assert_stopped(lab, load(outcome.folder))


def test_path_that_would_leave_the_arena_is_refused_before_the_robot_moves(tmp_path):
    plans = [phase_plans(PROFILE, path="square", duration=30.0, validation=0.0, shape={"side": 1.5})[0]]
    outcome, lab = _run(tmp_path, plans)
    assert outcome.status == "aborted" and outcome.exit_code == 2
    assert "would leave the camera's view" in outcome.reason
    assert _nonzero_speed_commands(lab) == []  # it never moved
    data = load(outcome.folder)
    assert data.manifest["reason"] == outcome.reason
    assert data.phase_names == ("setup",)  # what was recorded at rest is kept


def test_a_stop_as_the_first_phase_begins_leaves_a_loadable_session(tmp_path):
    def stopper(exp, rig):
        def on(event):
            if type(event).__name__ == "PhaseStarted":
                exp.request_stop("stopped by SIGINT")  # before the phase's first reading

        return on

    outcome, lab = _run(tmp_path, _circle(), subscribe=stopper)
    assert outcome.status == "aborted" and outcome.exit_code == 130
    data = load(outcome.folder)
    assert data.phase_names == ("setup",) and len(data.encoders) > 5  # the rows at rest are kept
    assert any(e["kind"] == "phase_start" for e in data.events)  # and the log says it had begun
    _assert_stopped(lab, data)


def test_robot_link_failure_aborts_with_exit_3(tmp_path):
    def unplug(exp, rig):
        return _after(0.1, lambda: rig.sim.robot.inject("disconnect", duration=60.0))

    outcome, _ = _run(tmp_path, _circle(), subscribe=unplug)
    assert outcome.status == "aborted" and outcome.exit_code == 3
    data = load(outcome.folder)
    assert data.status == "aborted" and data.manifest["reason"] == outcome.reason
    # The driver's own sentence, mapped by labtool.errors.device_error; stopping failed too, and says so.
    assert isinstance(outcome.error, RobotFailure)
    assert outcome.reason.startswith("the serial port") and "and stopping the robot failed" in outcome.reason


# --------------------------------------------------------------------------- every end through the finaliser


class _Bug(Exception):
    """What a subscriber with a bug raises (the app's bridge, the live RLS)."""


def test_an_exception_in_a_subscriber_stops_the_robot_aborts_the_session_and_propagates(tmp_path):
    def buggy(exp, rig):
        def fail():
            raise _Bug("the bridge divided by zero")

        return _after(0.2, fail)

    lab = LabRun(_request(tmp_path, _circle()))
    lab.subscribe(buggy(lab.experiment, lab.rig))
    seen = []
    lab.subscribe(seen.append)  # a subscriber after the failing one still sees the ending
    with pytest.raises(_Bug, match="divided by zero"):
        lab.run()
    data = load(lab.folder)
    assert data.status == "aborted"
    assert data.manifest["reason"] == "_Bug: the bridge divided by zero"
    assert any(e["kind"] == "error" and e["message"].startswith("_Bug") for e in data.events)
    _assert_stopped(lab, data)
    assert type(seen[-1]).__name__ == "Finished" and seen[-1].status == "aborted"


def test_an_exception_in_the_loop_stops_the_robot_before_it_propagates(tmp_path):
    lab = LabRun(_request(tmp_path, _circle()))
    robot = lab.rig.robot
    read = robot.read_encoders
    calls = []

    def broken():
        calls.append(1)
        if len(calls) > 50:  # some 3 s into the run, while it drives
            raise ZeroDivisionError("float division by zero")
        return read()

    robot.read_encoders = broken
    with pytest.raises(ZeroDivisionError):
        lab.run()
    data = load(lab.folder)
    assert data.status == "aborted" and data.manifest["reason"] == "ZeroDivisionError: float division by zero"
    assert _nonzero_speed_commands(lab)  # it was driving when the bug struck
    _assert_stopped(lab, data)


def test_an_exception_in_a_subscriber_at_the_stop_still_finalises_the_session(tmp_path):
    def on(event):
        if type(event).__name__ == "Finished":
            raise _Bug("the app's screen was gone")

    lab = LabRun(_request(tmp_path, _short()))
    lab.subscribe(on)
    with pytest.raises(_Bug):
        lab.run()
    data = load(lab.folder)
    assert data.status == "complete"  # the run itself ended well, and the recorder wrote it first
    _assert_stopped(lab, data)


def test_a_full_disk_aborts_the_run_and_keeps_its_ending(tmp_path):
    """The disk fills a fifth into a run: the robot is stopped, and the folder still ends `aborted` with
    its reason, the final 0,0 and robot_stop, in the space the writer set aside when it started.

    On a real size-limited tmpfs where this machine lets the test mount one (root, or unprivileged user
    namespaces); elsewhere, as on most CI runners, on a disk injected under the writer's os.write.
    """
    if can_mount_tmpfs():
        result = mount_and_run(tmp_path)
    else:
        with InjectedDisk(tmp_path) as disk:
            result = run_until_full(tmp_path, disk.fill)
    assert result["status"] == "aborted" and result["exit_code"] == 2, result
    assert "No space left on device" in result["reason"] and "free disk space" in result["reason"]
    assert result["last_command"] == "D,0,0" and result["wheel_speeds"] == pytest.approx([0, 0], abs=1e-6)
    folder = tmp_path / "s"
    data = load(folder)
    assert data.status == "aborted" and data.manifest["reason"] == result["reason"]
    assert data.warnings == ()  # no line cut short: what was written, was written whole
    assert (data.commands.left[-1], data.commands.right[-1]) == (0, 0)
    kinds = [e["kind"] for e in data.events]
    assert kinds[-2:] == ["robot_stop", "error"] and data.events[-1]["message"] == result["reason"]
    # Nothing lost: the rows the run sent after the disk filled are there too, up to its stop.
    assert data.encoders.t[-1] > result["filled_at"]
    assert data.commands.t[-1] >= data.encoders.t[-1] - 0.2
    assert not (folder / RESERVE_FILE).exists()


def test_a_session_that_never_ran_is_ended_aborted(tmp_path):
    with LabRun(_request(tmp_path, _circle())) as lab:
        manifest = json.loads((lab.folder / "session.json").read_text())
        assert manifest["status"] == "recording"  # the folder exists before the robot moves
    manifest = json.loads((lab.folder / "session.json").read_text())
    assert manifest["status"] == "aborted"
    assert manifest["reason"] == "the run was cancelled before the robot moved"
    assert _nonzero_speed_commands(lab) == []
    assert lab.rig.sim.robot.received()[-1] == "D,0,0"  # closing the rig stops the robot


# --------------------------------------------------------------------------- the link's faults


def test_link_faults_are_recorded_one_by_one_with_totals_in_the_summary(tmp_path):
    outcome, lab = _run(tmp_path, _circle(), fault_rate=0.06, seed=5)
    assert outcome.status == "complete", outcome.reason
    data = load(outcome.folder)
    link = [e for e in data.events if e["kind"] == "link"]
    stats = lab.rig.robot.stats
    reported = stats.timeouts + stats.garbled + stats.out_of_step + stats.rejected + stats.stray
    reported += stats.reconnects + stats.resets
    faults = [e for e in link if e["event"] != "resync"]
    assert len(faults) >= 5 and len(faults) == reported
    assert len(link) - len(faults) == stats.resyncs  # each barrier sent is recorded too
    assert {e["event"] for e in link} <= {
        "timeout", "garbled", "out_of_step", "rejected", "stray", "reconnect", "reset", "resync"
    }  # fmt: skip
    assert all(e["detail"] for e in link)
    assert all(0.0 <= e["t"] <= data.phases[-1].t1 + 1.0 for e in link)
    summary = data.manifest["summary"]["link"]
    assert summary == {"faults": len(faults), "retries": stats.retries, "resyncs": stats.resyncs}
    assert stats.retries > 0
    # A replay gives them back as the events they were.
    from labtool.session.playback import session_events

    replayed = [e for e in session_events(data) if type(e).__name__ == "LinkEvent"]
    assert [(e.kind, e.detail) for e in replayed] == [(e["event"], e["detail"]) for e in link]


# --------------------------------------------------------------------------- drive modes, real time, signals


@pytest.mark.timeout(60)
def test_short_realtime_run_over_a_pseudo_terminal(tmp_path):
    outcome, lab = _run(tmp_path, _short(), realtime=True)
    assert outcome.status == "complete", outcome.reason
    assert lab.rig.robot_info["port"].startswith("/dev/")
    data = load(outcome.folder)
    assert data.phase_names == ("identification",) and len(data.encoders) > 20
    assert data.encoders.rtt is not None and np.all(data.encoders.rtt > 0)
    _assert_stopped(lab, data)


def _labtool(*args: str, script: str | None = None, **kw) -> subprocess.Popen:
    """`labtool ARGS` in a fresh interpreter (after `script`, when given: a test's hook)."""
    code = f"{script or ''}\nimport sys\nfrom labtool.cli import main\nsys.exit(main(sys.argv[1:]))\n"
    return subprocess.Popen(
        [sys.executable, "-c", code, *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **kw,
    )


def _wait_for(path: Path, proc: subprocess.Popen, seconds: float = 30.0) -> None:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline and not path.exists() and proc.poll() is None:
        time.sleep(0.05)
    assert path.exists(), f"{path} never appeared"


def _ended(proc: subprocess.Popen, timeout: float = 30.0) -> str:
    """The process's stderr once it has ended (killed, and the test failed, if it would not)."""
    try:
        _, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        raise
    return err


def _command_times(path: Path) -> list[float]:
    """The times of the commands.csv rows a running writer has flushed so far (not a row cut short)."""
    try:
        text = path.read_text()
    except FileNotFoundError:
        return []
    times = []
    for line in text.split("\n")[1:-1]:  # the header, and what follows the last newline
        with contextlib.suppress(ValueError):
            times.append(float(line.split(",")[0]))
    return times


def _driving_subprocess(folder: Path, seconds: float) -> subprocess.Popen:
    """`labtool run` in real time over a pty, once its folder shows it has driven for `seconds`.

    Its first command starts the identification, and the writer flushes encoders before commands:
    rows on disk that span `seconds` of commands mean as much driving is recorded, however slowly
    the machine started the process.
    """
    proc = _labtool("run", "--realtime", "--path", "circle", "--radius", "0.1", "--duration", "60",
                    "--validation", "0", "--image-size", "640x480", "--out", str(folder))  # fmt: skip
    path = folder / "commands.csv"
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline and proc.poll() is None:
        times = _command_times(path)
        if times and times[-1] - times[0] >= seconds:
            return proc
        time.sleep(0.05)
    proc.kill()
    _, err = proc.communicate()
    raise AssertionError(f"the run did not drive for {seconds} s: {_command_times(path)[-1:]}\n{err}")


LONG_CIRCLE = ("--path", "circle", "--radius", "0.1", "--duration", "900")  # never ends by itself in a test
SHORT_PATH = ("--path", "generic", "--bound", "0.3", "--duration", "2")


def _fast_subprocess(folder: Path, *path: str, script: str | None = None) -> subprocess.Popen:
    return _labtool("run", "--robot", "mock", "--camera", "sim", "--fast", *path, "--validation", "0",
                    "--image-size", "640x480", "--out", str(folder), script=script)  # fmt: skip


def _assert_finalised_by(folder: Path, sig: signal.Signals) -> None:
    data = load(folder)
    assert data.status == "aborted"
    assert data.manifest["reason"] == f"stopped by {sig.name}"
    assert any(e["kind"] == "robot_stop" for e in data.events)
    assert (data.commands.left[-1], data.commands.right[-1]) == (0, 0)


EXIT = {signal.SIGTERM: 143, signal.SIGHUP: 130, signal.SIGINT: 130}


@pytest.mark.timeout(90)
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT])
def test_signals_stop_the_robot_and_finalise_the_session(tmp_path, sig):
    folder = tmp_path / "sig"
    proc = _driving_subprocess(folder, 0.5)
    proc.send_signal(sig)
    err = _ended(proc)
    assert proc.returncode == EXIT[sig], err
    _assert_finalised_by(folder, sig)
    assert "Traceback" not in err


@pytest.mark.timeout(90)
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_during_a_fast_run_exits_with_its_code_once_finalised(tmp_path, sig):
    folder = tmp_path / "fast"
    proc = _fast_subprocess(folder, *LONG_CIRCLE)
    _wait_for(folder / "commands.csv", proc)
    proc.send_signal(sig)
    err = _ended(proc)
    assert proc.returncode == EXIT[sig], err
    _assert_finalised_by(folder, sig)
    assert f"labtool: stopped by {sig.name}" in err and "Traceback" not in err


@pytest.mark.timeout(90)
def test_a_triple_ctrl_c_exits_130_once_finalised(tmp_path):
    folder = tmp_path / "ctrl-c"
    proc = _fast_subprocess(folder, *LONG_CIRCLE)
    _wait_for(folder / "commands.csv", proc)
    for _ in range(3):
        proc.send_signal(signal.SIGINT)
        time.sleep(0.02)
    err = _ended(proc)
    assert proc.returncode == 130, err
    _assert_finalised_by(folder, signal.SIGINT)
    assert "Traceback" not in err


# The estimate after a saved run, held until the test has sent its signal: the signal then lands
# in the estimate, wherever the machine's load puts the rest. Held in short sleeps: this script
# imports numpy before labtool.cli limits OpenBLAS to one thread, and a signal the kernel hands to
# one of OpenBLAS's threads does not cut the main thread's sleep short, so the handler ran only
# when a 60 s sleep ended (a fresh-clone CI run under load timed out on it).
SLOW_ESTIMATE = """
import sys, time
import labtool.estimation as estimation
_estimate = estimation.estimate_session
def _held(data, *args, **kwargs):
    print("test: estimating", file=sys.stderr, flush=True)
    for _ in range(600):
        time.sleep(0.1)
    return _estimate(data, *args, **kwargs)
estimation.estimate_session = _held
"""


@pytest.mark.timeout(90)
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_during_the_estimate_after_a_saved_run_exits_with_its_code(tmp_path, sig):
    folder = tmp_path / "estimating"
    proc = _fast_subprocess(folder, *SHORT_PATH, script=SLOW_ESTIMATE)
    lines = []
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        lines.append(line)
        if not line or line.startswith("test: estimating"):
            break
    assert lines[-1].startswith("test: estimating"), "".join(lines)
    proc.send_signal(sig)
    err = "".join(lines) + _ended(proc)
    assert proc.returncode == EXIT[sig], err
    assert load(folder).status == "complete"  # the run was saved before the signal
    assert f"labtool: stopped by {sig.name}" in err and "Traceback" not in err


@pytest.mark.timeout(60)
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_during_any_headless_command_exits_with_its_code(make_session, sig):
    proc = _labtool("estimate", str(make_session("est", duration=20.0, validation=0.0)), script=SLOW_ESTIMATE)
    line = ""
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and not line.startswith("test: estimating"):
        line = proc.stderr.readline() or "(ended)"
    proc.send_signal(sig)
    err = _ended(proc)
    assert proc.returncode == EXIT[sig], err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1


@pytest.mark.timeout(90)
def test_sigkill_mid_run_leaves_a_loadable_session(tmp_path):
    folder = tmp_path / "killed"
    proc = _driving_subprocess(folder, 1.0)  # the identification began some 0.4 s into the session
    os.kill(proc.pid, signal.SIGKILL)
    _ended(proc)
    data = load(folder)
    assert data.status == "interrupted"
    assert len(data.encoders) > 10 and data.phase("identification").t1 > 1.0


@pytest.mark.parametrize("drive", ["speed", "horizon"])
def test_what_each_drive_mode_guarantees_when_the_host_dies(tmp_path, drive):
    """A host that dies sends nothing more: with position targets the robot stops by itself."""

    def die(exp, rig):
        rig.robot.stop = lambda: None  # from now on nothing reaches the robot, as after a kill -9

        def on(event):
            if isinstance(event, Progress) and event.phase_fraction > 0.3:
                raise KeyboardInterrupt

        return on

    # Four laps, stopped 9 s in: the simulated robot drives both wheels forward there in either mode (with
    # position targets it runs both wheels at the slower one's J speed, so its path wanders early on).
    outcome, lab = _run(
        tmp_path, _circle(30.0), subscribe=die, options=RunOptions(drive=drive, horizon=0.5)
    )
    assert outcome.status == "aborted"
    received = lab.rig.sim.robot.received()
    if drive == "horizon":
        assert any(c.startswith("C,") for c in received)
        assert any(c.startswith("J,") for c in received)
        assert load(outcome.folder).phases[0].info["command_mode"] == "horizon"
    lab.rig.clock.sleep(1.0)  # one second after the last command
    speeds = lab.rig.sim.robot.truth().wheel_speeds
    if drive == "horizon":
        assert speeds == pytest.approx((0.0, 0.0), abs=1e-6)  # stopped within the horizon
    else:
        assert min(abs(s) for s in speeds) > 1.0  # still driving: speed mode relies on the host


def test_the_engine_options_reach_the_robot_from_the_cli_and_from_the_app(tmp_path, capsys):
    from labtool.cli import main
    from labtool.tui.choices import CalibrationWork, CameraChoice, RobotChoice
    from labtool.tui.lab import run_experiment

    args = ["run", "--path", "generic", "--bound", "0.3", "--duration", "2", "--validation", "0",
            "--image-size", "640x480", "--drive", "horizon", "--horizon", "0.4",
            "--marker-timeout", "1.5"]  # fmt: skip
    main([*args, "--out", str(tmp_path / "cli")])
    capsys.readouterr()
    data = load(tmp_path / "cli")
    assert data.status == "complete" and data.phases[0].info["command_mode"] == "horizon"
    # The app: the same options object, through the same facade.
    options = RunOptions(drive="horizon", horizon=0.4, marker_timeout=1.5)
    started = []
    outcome = run_experiment(
        RobotChoice(seed=2),
        CameraChoice(image_size=SMALL),
        CalibrationWork(),
        PROFILE,
        _short(),
        sessions_root=tmp_path / "app",
        path_kind="generic",
        subscribers=[],
        on_start=started.append,
        options=options,
    )
    assert outcome.status == "complete", outcome.reason
    (lab,) = started
    assert lab.experiment.options is options
    assert any(c.startswith("C,") for c in lab.rig.sim.robot.received())
    data = load(outcome.folder)
    assert data.phases[0].info["command_mode"] == "horizon"
    assert data.manifest["software"]["component"] == "tui"


def test_bad_engine_options_are_refused_before_anything_opens(tmp_path, capsys):
    from labtool.cli import main

    args = ["run", "--duration", "5", "--validation", "0", "--out", str(tmp_path / "x")]
    assert main([*args, "--drive", "horizon", "--horizon", "0.01"]) == 2
    assert "--horizon (0.01 s) must be longer than the robot period" in capsys.readouterr().err
    assert main([*args, "--marker-timeout", "0"]) == 2
    assert not (tmp_path / "x").exists()


def test_a_simulated_run_tracks_through_the_calibration_it_is_given(tmp_path, capsys):
    """With --calibration, the simulated lab maps pixels as a lab would: a camera placed 1 % too
    high in the calibration makes every length, and so both radii, 1 % too large."""
    from labtool.capture.rig import camera_model_of, sim_pinhole
    from labtool.cli import main

    true_model = camera_model_of(sim_pinhole(SMALL), 0.035)
    d = true_model.to_dict()
    centre = true_model.camera_centre()
    raised = centre + np.array([0.0, 0.0, 0.01 * (centre[2] - 0.035)])
    d["t"] = (-(np.asarray(d["R"]) @ raised)).tolist()
    wrong = tmp_path / "camera.json"
    wrong.write_text(json.dumps(d))
    args = ["run", "--duration", "12", "--validation", "0", "--image-size", "640x480", "--json"]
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
