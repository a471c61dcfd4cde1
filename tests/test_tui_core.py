"""The plain pieces under the app: replay events, the engine bridge, the live RLS, tables, path planning.

These run without a terminal; the Pilot and tmux tests drive the same code
through the screens.
"""

from __future__ import annotations

import itertools
import math
import re
from dataclasses import replace

import numpy as np
import pytest
from tui_pilot import RESULTS

from drivers.clock import SimulatedClock
from labtool.errors import BadInput, CameraFailure
from labtool.estimation import estimate_session
from labtool.export.tables import (
    legend_lines,
    note_lines,
    parameter_rows,
    render_text,
    validation_caption,
    validation_rows,
    with_std,
)
from labtool.kinematics.odometry import dead_reckon_counts
from labtool.kinematics.params import Params
from labtool.kinematics.profiles import load_profile
from labtool.planning.arena import Arena
from labtool.planning.bound import planned_bound, predict_phases
from labtool.planning.choice import phase_plans
from labtool.planning.paths import PathRejected, make_path, predict
from labtool.session.events import (
    EncoderSample,
    Finished,
    PhaseEnded,
    PhaseStarted,
    PoseSample,
    Progress,
)
from labtool.session.playback import Playback, session_events
from labtool.session.reader import load
from labtool.tui.bridge import EngineBridge, LiveRls
from labtool.tui.choices import CalibrationWork
from labtool.tui.lab import grab_frame, load_profile_file, load_views, save_profile
from labtool.tui.run_model import RunModel
from labtool.tui.state import RunHandle
from labtool.vision.camera_model import CameraModel

PROFILE = load_profile("khepera2")


@pytest.fixture
def session(make_session):
    return load(make_session("s", duration=30.0, validation=15.0, seed=3))


# --------------------------------------------------------------------------- playback


def test_replay_events_are_the_session_rows_in_time_order(session):
    events = list(session_events(session))
    kinds = [type(e).__name__ for e in events]
    assert kinds.count("EncoderSample") == len(session.encoders)
    assert kinds.count("PoseSample") == len(session.poses)
    assert kinds.count("CommandSent") == len(session.commands)
    starts = [e for e in events if isinstance(e, PhaseStarted)]
    assert [p.name for p in starts] == ["identification", "validation"]
    assert isinstance(events[-1], Finished) and events[-1].status == "complete"
    times = [e.t for e in events]
    assert all(b >= a for a, b in itertools.pairwise(times))
    # Progress once a second of session time, with the camera rate of the data.
    progress = [e for e in events if isinstance(e, Progress)]
    assert len(progress) == pytest.approx(session.encoders.t[-1] - session.encoders.t[0], abs=2)
    rates = [p.camera_rate for p in progress[5:]]
    assert np.median(rates) == pytest.approx(1 / np.median(np.diff(session.poses.t)), rel=0.1)


def test_replay_is_paced_by_its_speed_and_can_be_stopped(session):
    span = session.encoders.t[-1] - min(session.encoders.t[0], session.poses.t[0])
    clock = SimulatedClock()
    assert Playback(session, speed=10.0, clock=clock).run(lambda e: None)
    assert clock.now() == pytest.approx(span / 10.0, abs=0.06)

    seen: list = []
    playback = Playback(session, speed=None)

    def stop_at_validation(event):
        seen.append(event)
        if isinstance(event, PhaseStarted) and event.name == "validation":
            playback.stop()

    assert playback.run(stop_at_validation) is False
    assert isinstance(seen[-1], PhaseStarted) and not any(isinstance(e, Finished) for e in seen)


# --------------------------------------------------------------------------- bridge and live estimate


class _Wall:
    """A wall clock the test moves by hand."""

    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_bridge_batches_and_restarts_nominal_odometry_at_each_phase(session):
    batches = []
    wall = _Wall()
    bridge = EngineBridge(batches.append, PROFILE, wall=wall)
    for event in session_events(session):
        bridge(event)
    bridge.flush()
    # The wall clock never moved: only phase boundaries and the end flushed a batch.
    assert len(batches) == 5  # 2 starts, 2 ends (each urgent), the final Finished
    model = RunModel(replay=True, status="replaying")
    for batch in batches:
        model.apply(batch)
    assert model.status == "complete"
    assert len(model.camera_x) == int(session.poses.is_ok.sum())
    assert [p.name for p in model.phases] == ["identification", "validation"]
    # The odometry of the validation phase: nominal dead reckoning from the camera pose at its start.
    phase = session.phase("validation")
    t, x, y, _ = session.poses.ok()
    k0 = int(np.searchsorted(t, phase.t0, side="right")) - 1
    enc = session.encoders
    inside = (enc.t >= phase.t0) & (enc.t <= phase.t1)
    first = int(np.argmax(inside))
    rows = slice(first - 1, int(np.flatnonzero(inside)[-1]) + 1)  # from the reading before the phase
    xs, ys, _ = dead_reckon_counts(
        right=enc.right[rows],
        left=enc.left[rows],
        params=PROFILE.nominal,
        ticks_per_rev=600,
        pose0=(x[k0], y[k0], session.poses.theta[session.poses.is_ok][k0]),
    )
    ox, oy = model.odometry[1]
    assert ox[-1] == pytest.approx(xs[-1], abs=1e-9) and oy[-1] == pytest.approx(ys[-1], abs=1e-9)
    # Nominal parameters drift away from what the camera saw (the whole point of calibrating).
    assert math.hypot(ox[-1] - x[-1], oy[-1] - y[-1]) > 0.005


def test_bridge_posts_at_its_interval_of_wall_time(session):
    batches = []
    wall = _Wall()
    bridge = EngineBridge(batches.append, PROFILE, interval=0.25, wall=wall)
    for event in session_events(session):
        if isinstance(event, EncoderSample):
            wall.t += 0.01  # 100 readings per wall second: four batches a second
        bridge(event)
    seconds = wall.t
    assert len(batches) == pytest.approx(4 * seconds + 5, rel=0.1)


def test_live_rls_follows_the_identification_phase_to_the_truth(session):
    live = LiveRls(PROFILE)
    at_end: Params | None = None
    after: list[Params | None] = []
    for event in session_events(session):
        live(event)
        if isinstance(event, PhaseEnded) and event.name == "identification":
            at_end = live.current()
        elif at_end is not None and isinstance(event, PoseSample):
            after.append(live.current())
    assert at_end is not None and after
    assert all(p == at_end for p in after)  # the validation phase is never fed to the estimate
    # The live estimate is the offline recursive estimate of the same phase, to rounding, and that is
    # within 3 standard deviations of the truth; nominal is not (its wheelbase is 2.3 % off, 3.5 sigma).
    offline = estimate_session(session, ["rls"], validation=False).estimates["rls"]
    np.testing.assert_allclose(at_end.as_array(), offline.params.as_array(), rtol=1e-9)
    truth = session.truth.as_array()
    assert np.all(np.abs(at_end.as_array() - truth) < 3 * offline.std)
    assert np.any(np.abs(session.nominal.as_array() - truth) > 3 * offline.std)


def test_live_rls_is_cut_at_camera_gaps_as_the_batch_rls_is(session):
    """The camera lost the robot twice in the identification phase (1 s and 0.4 s): the app's live
    estimate at the phase's end is still the offline rls of the phase, to rounding."""
    t0 = session.phase("identification").t0
    poses = session.poses
    status = poses.status.copy()
    for a, b in ((t0 + 9.0, t0 + 10.0), (t0 + 17.0, t0 + 17.4)):
        status[(poses.t >= a) & (poses.t <= b)] = "missing"
    blinded = replace(session, poses=replace(poses, status=status))
    live = LiveRls(PROFILE)
    at_end: Params | None = None
    for event in session_events(blinded):
        live(event)
        if isinstance(event, PhaseEnded) and event.name == "identification":
            at_end = live.current()
    offline = estimate_session(blinded, ["rls"], validation=False).estimates["rls"]
    assert at_end is not None
    np.testing.assert_allclose(at_end.as_array(), offline.params.as_array(), rtol=1e-9)


def test_run_handle_applies_an_early_stop_when_the_engine_arrives():
    handle = RunHandle()
    handle.stop("stopped by the operator")
    handle.stop("stopped by SIGHUP")  # the first reason stands
    reasons: list[str] = []
    handle.attach(reasons.append)
    assert reasons == ["stopped by the operator"]
    handle.stop("again")
    assert reasons == ["stopped by the operator", "again"]  # a stopper must tolerate repeats
    assert handle.stop_reason == "stopped by the operator"


# --------------------------------------------------------------------------- tables


def test_parameter_rows_show_each_method_in_mm_with_std_and_crlb_ratio():
    header, rows = parameter_rows(RESULTS, truth=Params(0.00795, 0.00803, 0.0542), nominal=PROFILE.nominal)
    assert header == ["method", "r_right mm", "r_left mm", "wheelbase mm", "σ/CRLB"]
    assert rows == [
        ["nominal", "8.0000", "8.0000", "53.000", ""],
        ["paper", "7.9515 ± 0.0013", "8.0306 ± 0.0015", "54.218 ± 0.071", "11.2 13.9 38.8"],
        ["four_param", "7.9379", "8.0469", "54.227", ""],
        [
            "ml *",
            "7.95020 ± 0.00010",
            "8.03060 ± 0.00010",
            "54.1920 ± 0.0020",
            "1.0 1.0 1.0",
        ],  # from the crlb block; each ± with two significant digits, its value to the same decimals
        ["CRLB", "± 0.00010", "± 0.00010", "± 0.0020", ""],
        ["true (sim)", "7.9500", "8.0300", "54.200", ""],
    ]
    # A results object carries its session's nominal values, which win over the app's profile.
    own = {**RESULTS, "nominal": {"r_right": 0.0081, "r_left": 0.0079, "wheelbase": 0.055}}
    assert parameter_rows(own, nominal=PROFILE.nominal)[1][0] == ["nominal", "8.1000", "7.9000", "55.000", ""]
    assert parameter_rows({"methods": {}})[1] == []  # nothing known, nothing made up


def test_without_a_validation_phase_the_rows_are_the_cross_validation_and_say_so():
    cv = {
        "kind": "time-blocked cross-validation",
        "note": "...",
        "blocks": 4,
        "nominal": {"pos_rms": 0.05, "pos_max": 0.09, "pos_final": 0.02, "heading_rms": 0.1},
        "ml": {"pos_rms": 0.002, "pos_max": 0.004, "pos_final": 0.001, "heading_rms": 0.01},
    }
    results = {**RESULTS, "validation": None, "cross_validation": cv}
    assert validation_rows(results)[1] == [
        ["nominal", "50.0", "90.0", "20.0", "5.73"],
        ["ml", "2.0", "4.0", "1.0", "0.57"],
    ]
    assert "no validation phase" in validation_caption(results) and "4 blocks" in validation_caption(results)
    assert validation_caption({**RESULTS, "validation": None}) is None


def test_the_text_rendering_is_the_rows_in_columns():
    text = render_text(RESULTS, truth=Params(0.00795, 0.00803, 0.0542))
    lines = text.splitlines()
    assert lines[0] == "session 20261213T101500Z-generic: identifiable (condition 8.1)"
    header, rows = parameter_rows(RESULTS, truth=Params(0.00795, 0.00803, 0.0542))
    for cells, line in zip([header, *rows], lines[1:], strict=False):
        assert re.split(r"\s{2,}", line.strip()) == [c for c in cells if c]  # columns 2+ spaces apart
    assert "ml *" in text and "CRLB" in text and "validation error on the validation phase" in text
    assert lines[-1] == "warning: " + RESULTS["warnings"][0]
    widths = {len(line) for line in lines[1 : 1 + len(rows) + 1]}
    assert max(widths) - min(widths) < 20  # columns, not ragged text


def test_a_bound_that_does_not_exist_is_a_dash_never_a_zero():
    # The Fisher information of a circle is singular: its pseudo-inverse gives 0.0 for the wheelbase.
    circle = {**RESULTS, "crlb": {"r_right": 1.0e-7, "r_left": 1.0e-7, "wheelbase": 0.0}}
    rows = {r[0]: r for r in parameter_rows(circle)[1]}
    assert rows["CRLB"] == ["CRLB", "± 0.00010", "± 0.00010", "—", ""]
    assert rows["paper"][4] == "11.2 13.9 —" and rows["ml *"][4] == "1.0 1.0 —"
    assert "—: no bound, the data cannot identify that parameter" in render_text(circle)
    # Data that identify nothing: no bound at all, whatever numbers the pseudo-inverse gave.
    unidentified = {**RESULTS, "identifiability": {"ok": False, "condition": 150.0, "message": "arcs"}}
    rows = {r[0]: r for r in parameter_rows(unidentified)[1]}
    assert rows["CRLB"][1:4] == ["—", "—", "—"] and rows["ml *"][4] == "— — —"
    assert "± 0.0000" not in render_text(unidentified) and "0.0 0.0" not in render_text(unidentified)


def test_a_small_bound_is_printed_with_two_significant_digits_never_as_zero():
    # A precise camera (the demo's lab: 0.06 mm poses) gives bounds of a few hundredths of a micrometre:
    # to the table's 4 decimals of a millimetre they read '± 0.0000'.
    tiny = {**RESULTS, "crlb": {"r_right": 3.4e-8, "r_left": 3.6e-8, "wheelbase": 2.5e-7}}
    rows = {r[0]: r for r in parameter_rows(tiny)[1]}
    assert rows["CRLB"] == ["CRLB", "± 0.000034", "± 0.000036", "± 0.00025", ""]
    assert not re.search(r"± 0\.0+(?![0-9])", render_text(tiny))  # no ± that reads as zero
    for cell in rows["CRLB"][1:4]:  # read back, each is its bound to two significant digits
        assert float(cell.split("± ")[1]) > 0
    # A large one keeps the table's decimals (which already show two digits or more).
    assert with_std(0.0542, 1.46e-4, 3) == "54.200 ± 0.146"
    assert with_std(0.0542, 9.0e-6, 3) == "54.2000 ± 0.0090"  # 0.009 would be one digit
    assert with_std(0.0079, None, 4) == "7.9000"


def test_under_the_table_what_the_star_and_the_bound_mean_and_why_the_default():
    reason = "ml: lowest validation error, 0.2 mm RMS (paper 17.4 mm)"
    lines = legend_lines({**RESULTS, "default_reason": reason})
    assert lines[0] == f"* the default, used for exports: {reason}"
    assert "± one standard deviation σ" in lines[1] and "Cramér-Rao bound" in lines[1]
    assert legend_lines(RESULTS)[0] == "* the default, used for exports: ml"  # an older results.json
    text = render_text({**RESULTS, "default_reason": reason})
    table_end = text.index("CRLB")
    assert text.index(reason) > table_end  # under the table, in every front end's text


def test_the_bounds_noise_is_named_by_the_pose_source_the_results_record():
    noise = {"sigma_xy": 0.00049, "sigma_theta": math.radians(0.32)}
    # A results.json written before data.pose_source: every session then had a camera.
    assert "camera noise (0.49 mm, 0.32°)" in legend_lines({**RESULTS, "noise": noise})[1]
    mocap = {"pose_source": {"kind": "motion-capture", "heading": True}}
    pooled = {**RESULTS, "noise": noise, "data": {"s1": mocap, "s2": mocap}}  # each session's own
    assert "motion capture noise (0.49 mm, 0.32°)" in legend_lines(pooled)[1]
    assert "camera" not in legend_lines(pooled)[1]


def test_the_serial_correlation_warning_is_said_once():
    results = {
        **RESULTS,
        "default": "paper",
        "default_reason": "paper: its validation error is within the noise of the lowest",
        "warnings": [
            "the ml residuals are serially correlated (lag-1 0.62; wheel slip): its uncertainty is widened",
            "ml's residuals are serially correlated (wheel slip or a camera error), so paper is the default",
            "the robot turned almost only counter-clockwise",
            "the robot turned almost only counter-clockwise",
        ],
    }
    notes = note_lines(results)
    assert sum("serially correlated" in n for n in notes) == 1
    assert notes.count("warning: the robot turned almost only counter-clockwise") == 1


def test_validation_rows_in_mm_and_degrees_and_missing_values_as_dashes():
    _, rows = validation_rows(RESULTS)
    assert rows == [["nominal", "76.4", "141.4", "44.7", "14.84"], ["ml", "0.2", "0.4", "0.3", "0.13"]]
    _, rows = validation_rows({"validation": {"paper": {"pos_rms": None}}})
    assert rows == [["paper", "-", "-", "-", "-"]]
    assert validation_rows({})[1] == []


# --------------------------------------------------------------------------- path planning


def test_planned_phases_are_checked_as_the_engine_checks_them():
    arena = Arena.rectangle(-0.9, 0.9, -0.65, 0.65)
    plans = phase_plans(PROFILE, path="generic", duration=30.0, validation=20.0, seed=2)
    predicted = predict_phases(plans, PROFILE, arena=arena, pose0=(0.0, 0.0, 0.0))
    assert [name for name, _ in predicted] == ["identification", "validation"]
    end = predicted[0][1]
    start = predicted[1][1]
    assert (start.x[0], start.y[0]) == pytest.approx((end.x[-1], end.y[-1]))  # one after the other
    too_big = phase_plans(PROFILE, path="square", duration=30.0, validation=0.0, shape={"side": 1.5})
    with pytest.raises(PathRejected, match="would leave the camera's view"):
        predict_phases(too_big, PROFILE, arena=arena, pose0=(0.0, 0.0, 0.0))


def test_a_circle_alone_cannot_identify_the_parameters_but_a_generic_path_can():
    circle = planned_bound([predict(make_path("circle", 60.0, PROFILE), PROFILE)], PROFILE)
    assert not circle.ok and "turns both ways" in circle.message
    generic = planned_bound([predict(make_path("generic", 60.0, PROFILE, seed=1), PROFILE)], PROFILE)
    assert generic.ok and generic.message == ""
    # A bound, in metres, of the order the notes measure for 2 mm camera noise: micrometres.
    assert 1e-7 < generic.std["r_right"] < 1e-5 and 1e-7 < generic.std["wheelbase"] < 1e-4
    longer = planned_bound([predict(make_path("generic", 240.0, PROFILE, seed=1), PROFILE)], PROFILE)
    assert longer.std["r_left"] < generic.std["r_left"]  # more data, a tighter bound


# --------------------------------------------------------------------------- operator mistakes


def test_calibration_mistakes_end_in_a_sentence(tmp_path):
    work = CalibrationWork()
    with pytest.raises(BadInput, match="nothing to save yet"):
        save_profile(work, tmp_path / "camera.json")
    with pytest.raises(BadInput, match="is not a folder of board images"):
        load_views(work, tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(BadInput, match="no images in"):
        load_views(work, tmp_path / "empty")
    intrinsics_only = CameraModel(image_size=(640, 480), K=np.diag([600.0, 600.0, 1.0]), dist=np.zeros(5))
    intrinsics_only.save(tmp_path / "intrinsics.json")
    with pytest.raises(BadInput, match="has no floor pose yet"):
        load_profile_file(work, tmp_path / "intrinsics.json")
    with pytest.raises(BadInput, match="give the camera"):
        grab_frame("  ")
    with pytest.raises(CameraFailure, match="not a device number"):
        grab_frame(str(tmp_path / "no-such-camera.mp4"))


# --------------------------------------------------------------------------- the app's log


NATIVE = """
import os, sys
from pathlib import Path
from labtool.tui.terminal import native_output_to_log

with native_output_to_log(Path(sys.argv[1])) as log:
    os.write(2, b"[ WARN:0@4.363] global cap.cpp:212 a native library's line\\n")
    sys.stderr.write("a stray Python line\\n")
    sys.stderr.flush()
    sys.__stderr__.write("DRAWN ON THE TERMINAL\\n")
    sys.__stderr__.flush()
    print("log:", log, file=sys.__stderr__, flush=True)
os.write(2, b"after the app\\n")
"""


@pytest.mark.timeout(30)
def test_native_stderr_goes_to_the_log_while_the_app_draws_on_the_terminal(tmp_path):
    """What OpenCV writes to file descriptor 2 lands in the log; Textual's sys.__stderr__ on the screen."""
    import os
    import pty
    import subprocess
    import sys

    log = tmp_path / "state" / "app.log"
    master, slave = pty.openpty()
    proc = subprocess.Popen([sys.executable, "-c", NATIVE, str(log)], stdin=slave, stdout=slave, stderr=slave)
    os.close(slave)
    shown = b""
    while True:
        try:
            chunk = os.read(master, 4096)
        except OSError:
            break
        if not chunk:
            break
        shown += chunk
    os.close(master)
    assert proc.wait(timeout=10) == 0
    screen = shown.decode()
    assert "DRAWN ON THE TERMINAL" in screen and f"log: {log}" in screen and "after the app" in screen
    assert "WARN" not in screen and "stray" not in screen
    written = log.read_text()
    assert "--- labtool app, pid" in written
    assert "global cap.cpp:212 a native library's line" in written and "a stray Python line" in written
