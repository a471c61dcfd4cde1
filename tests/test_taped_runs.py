"""Straight runs for the tape (issue 23), as the app drives them: planned, paced, recorded, stamped.

A `TapedRun` phase waits at rest for the operator's go (the floor is marked meanwhile, the camera
may lose the marker), drives its line between two rests and ends; the runs go forward and back in
turn. Recorded through the run facade on the simulated robot and camera (fast mode), stamped from
the counts (labtool.session.amend.recorded_runs), and added to the session with the simulated
camera's displacement as the tape: a fresh reader loads them.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from labtool.capture.rig import RigSpec
from labtool.capture.run import LabRun, RunRequest
from labtool.errors import BadInput
from labtool.kinematics.odometry import wheel_angles
from labtool.kinematics.profiles import load_profile
from labtool.planning.arena import Arena
from labtool.planning.bound import predict_phases
from labtool.planning.choice import PathPlan
from labtool.planning.paths import PathRejected
from labtool.planning.taped import REST, TapedRun
from labtool.session.amend import add_distances, recorded_runs
from labtool.session.data import Distance
from labtool.session.distances import REST_TRAVEL, REST_WINDOW, check_run, rolled, run_stamps
from labtool.session.events import EncoderSample
from labtool.session.reader import load

PROFILE = load_profile("khepera2")
LENGTH = 0.15


def test_a_taped_run_stands_still_until_go_then_drives_between_two_rests() -> None:
    run = TapedRun(PROFILE, LENGTH, 0.08)
    assert not run.go() and not run.waiting  # the engine has not reached its phase yet
    assert run.at(0.0) == (0.0, 0.0) and run.waiting and math.isinf(run.duration)
    assert run.at(30.0) == (0.0, 0.0)  # it waits as long as the operator takes
    assert run.go() and not run.go() and not run.waiting
    assert run.duration == pytest.approx(30.0 + 2 * REST + LENGTH / 0.08, abs=0.1)
    assert run.at(30.0 + 0.5 * REST) == (0.0, 0.0)
    left, right = run.at(30.0 + REST + 0.1)
    assert left == pytest.approx(right) and left > 0
    back = TapedRun(PROFILE, LENGTH, 0.08, backward=True)
    back.at(0.0)
    back.go()
    assert back.at(REST + 0.1) == pytest.approx((-left, -right))
    run.finish()  # ends it where it is
    assert run.at(31.5) == (0.0, 0.0) and run.finished


def test_the_path_choice_checks_the_taped_runs_and_plans_them_after_the_others() -> None:
    choice = PathPlan(duration=5.0, validation=0.0, taped_runs=2, taped_length=LENGTH)
    choice.check()
    plans = choice.plans(PROFILE)
    assert [p.name for p in plans] == ["identification", "tape", "tape"]
    assert [p.schedule.description["direction"] for p in plans[1:]] == ["forward", "backward"]
    for bad, words in [
        (dict(taped_runs=11), "whole number from 0 to 10"),
        (dict(taped_runs=1.5), "whole number from 0 to 10"),
        (dict(taped_length=0.01), "taped run must be from 0.05 to 20 m"),
        (dict(taped_length=math.nan), "taped run must be from 0.05 to 20 m"),
    ]:
        with pytest.raises(BadInput, match=words):
            PathPlan(**bad).check()  # type: ignore[arg-type]


def test_a_taped_run_that_would_leave_the_view_is_refused_before_anything_moves() -> None:
    plans = PathPlan(kind="circle", duration=5.0, validation=0.0, radius=0.1, taped_runs=1, taped_length=2.0)
    arena = Arena.rectangle(-0.5, 0.5, -0.5, 0.5)
    with pytest.raises(PathRejected, match="straight path would leave the camera's view"):
        predict_phases(plans.plans(PROFILE), PROFILE, arena=arena, pose0=(0.0, 0.0, 0.0))


@pytest.mark.timeout(120)
def test_recorded_taped_runs_are_stamped_at_rest_and_their_lengths_added(tmp_path) -> None:
    """Two runs, forward and back, the marker hidden for 3 s of the first wait (longer than the 2 s
    that stop a moving robot), then a third skipped: stamps at rest around each run driven."""
    choice = PathPlan(duration=2.0, validation=0.0, bound=0.3, taped_runs=3, taped_length=LENGTH)
    plans = choice.plans(PROFILE)
    tapes = [p.schedule for p in plans if isinstance(p.schedule, TapedRun)]
    rig = RigSpec(seed=3, image_size=(640, 480), realtime=False)
    request = RunRequest(plans=plans, profile=PROFILE, rig=rig, component="test", out=tmp_path / "s")
    waited: dict[int, float] = {}
    hidden = [False]
    with LabRun(request) as lab:
        camera = lab.rig.sim.camera
        render = camera.render
        camera.render = lambda pose, **kw: render(pose, **({"hide": ("front", "back")} if hidden[0] else kw))

        def operator(event: object) -> None:
            """Marks the floor for 4 s at each wait (hiding the LEDs for 3 of them), then says go;
            skips the third run."""
            if not isinstance(event, EncoderSample):
                return
            for k, tape in enumerate(tapes):
                if tape.waiting:
                    start = waited.setdefault(k, event.t)
                    hidden[0] = k == 0 and event.t - start < 3.0
                    if k == 2:
                        tape.finish()
                    elif event.t - start > 4.0:
                        assert tape.go()

        lab.subscribe(operator)
        outcome = lab.run()
    assert outcome.status == "complete", outcome.reason
    data = load(outcome.folder)
    assert data.phase_names == ("identification", "tape", "tape", "tape")
    assert (data.poses.status == "missing").sum() > 30  # the marker was out of sight at the first wait
    runs = recorded_runs(data)
    assert [stamps is None for _, stamps in runs] == [False, False, True]
    enc = data.encoders
    right, left = wheel_angles(enc.right, data.ticks_per_rev), wheel_angles(enc.left, data.ticks_per_rev)
    ok = data.poses.is_ok
    px, py, pt = data.poses.x[ok], data.poses.y[ok], data.poses.t[ok]
    lengths, ends = [], []
    for phase, stamps in runs[:2]:
        assert stamps is not None
        t0, t1 = stamps
        assert phase.t0 + 4.0 < t0 < t1 < phase.t1  # after the operator's wait, inside the phase
        for end in stamps:
            still = rolled(enc.t, right, left, end - REST_WINDOW, end + REST_WINDOW, data.nominal)
            assert still <= REST_TRAVEL
        at = [np.array([np.interp(s, pt, px), np.interp(s, pt, py)]) for s in stamps]  # the camera's tape
        lengths.append(float(np.hypot(*(at[1] - at[0]))))
        ends.append(at)
    assert lengths == pytest.approx([LENGTH, LENGTH], abs=0.003)  # planned with the nominal radii
    assert np.hypot(*(ends[1][1] - ends[0][0])) < 0.01  # the second came back along the first
    given = [Distance(*stamps, metres, 0.001) for (_, stamps), metres in zip(runs[:2], lengths, strict=True)]
    add_distances(outcome.folder, given)
    assert load(outcome.folder).distances == tuple(given)


def test_a_count_of_jitter_in_the_rest_is_not_the_run_s_start() -> None:
    """A count of encoder jitter during the wait (0.08 mm) is still by check_run's rule (REST_TRAVEL):
    the stamps fall around the run itself, not 0.5 s before the jitter, and check_run takes them."""
    tick = 2 * math.pi / 600
    t = np.arange(0.0, 20.0, 0.02)
    moving = (t > 10.0) & (t < 14.0)
    drive = np.cumsum(np.where(moving, 0.4, 0.0))  # rad of wheel per reading while driving
    right = np.round(drive / tick) * tick
    left = right.copy()
    left[(t > 2.0) & (t < 2.1)] += tick  # one count of jitter, early in the wait
    nominal = PROFILE.nominal
    stamps = run_stamps(t, right, left, 0.0, 20.0, nominal)
    assert stamps is not None
    t0, t1 = stamps
    assert 9.0 < t0 < 10.0 and 14.0 < t1 < 15.0, stamps
    travel = 0.5 * nominal.r_right * (right[-1] + left[-1])
    check_run(t, right, left, Distance(t0, t1, travel, 0.001), nominal, "the run")
