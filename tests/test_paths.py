import math

import numpy as np
import pytest

from labtool.errors import BadInput
from labtool.kinematics.profiles import load_profile
from labtool.planning.arena import Arena
from labtool.planning.paths import (
    CLOSED_LOOP_KINDS,
    OperatorDrive,
    PathRejected,
    check_path,
    make_path,
    predict,
)

PROFILE = load_profile("khepera2")


@pytest.mark.parametrize("kind", CLOSED_LOOP_KINDS)
def test_closed_loop_paths_return_to_their_start(kind):
    direction = "both" if kind == "square" else "ccw"
    schedule = make_path(kind, 60.0, PROFILE, direction=direction)
    p = predict(schedule, PROFILE, pose0=(0.1, -0.2, 0.7))
    assert schedule.closed_loop
    assert p.closure < 0.005
    turns = (p.theta[-1] - p.theta[0]) / (2 * math.pi)
    # Whole turns: the heading is back too. A figure 8 starts on a left arc and ends on a right
    # one, so its ramp up and ramp down both cost heading the same way (~4 degrees).
    assert abs(turns - round(turns)) < (0.02 if kind == "figure8" else 0.005)
    # Whole laps, as many as come nearest to what was asked.
    laps = schedule.description["laps"]
    lap = schedule.duration / laps
    assert laps == max(1, round(60.0 / lap))
    assert abs(schedule.duration - 60.0) <= lap / 2


def test_square_both_directions_turns_each_way():
    p = predict(make_path("square", 40, PROFILE, direction="both"), PROFILE)
    dtheta = np.diff(p.theta)
    assert dtheta.max() > 0.01 and dtheta.min() < -0.01
    assert abs(p.theta[-1]) < 0.01


def test_generic_is_seeded_bounded_and_turns_both_ways():
    a = make_path("generic", 100, PROFILE, seed=5, bound=0.4)
    b = make_path("generic", 100, PROFILE, seed=5, bound=0.4)
    c = make_path("generic", 100, PROFILE, seed=6, bound=0.4)
    assert np.array_equal(a.left, b.left) and not np.array_equal(a.left, c.left)
    p = predict(a, PROFILE)
    assert np.max(np.hypot(p.x, p.y)) < 0.4 * 1.15
    w = np.diff(p.theta)
    assert np.mean(w > 0.001) > 0.2 and np.mean(w < -0.001) > 0.2
    assert p.length > 5.0  # it keeps moving: ~0.08 m/s for 100 s


def test_commands_are_floats_not_rounded():
    s = make_path("circle", 20, PROFILE, speed=0.02)
    left, right = s.at(1.0)
    assert left != round(left) and right != round(right)
    assert s.at(-1.0) == (0.0, 0.0) and s.at(s.duration + 1) == (0.0, 0.0)


def test_path_leaving_the_arena_is_refused_with_the_reason():
    arena = Arena.rectangle(-0.5, 0.5, -0.4, 0.4)
    with pytest.raises(PathRejected, match=r"would leave the camera's view after .* s"):
        check_path(make_path("square", 30, PROFILE, side=0.8), PROFILE, arena=arena)
    with pytest.raises(PathRejected, match="nearer the middle"):
        check_path(make_path("circle", 30, PROFILE), PROFILE, arena=arena, pose0=(0.48, 0.0, 0.0))
    ok = check_path(make_path("figure8", 30, PROFILE, radius=0.12), PROFILE, arena=arena)
    assert ok.closure < 0.005


def test_too_fast_path_is_refused():
    with pytest.raises(PathRejected, match="calibration limit"):
        check_path(make_path("circle", 30, PROFILE, speed=0.3), PROFILE)


def test_operator_drive_keys_and_limits():
    drive = OperatorDrive(PROFILE)
    assert drive.at(0.0) == (0.0, 0.0)
    drive.press("up")
    left, right = drive.at(1.0)
    assert left > 0 and left == pytest.approx(right)
    drive.press("left")
    left, right = drive.at(1.0)
    assert right > left  # turning left: the right wheel is faster
    for _ in range(50):
        drive.press("up")
    assert max(abs(v) for v in drive.at(2.0)) <= PROFILE.experiment_max_units + 1e-9
    drive.stop()
    assert drive.at(3.0) == (0.0, 0.0)


def test_arena_clearance():
    arena = Arena.rectangle(0, 2, 0, 1)
    c = arena.clearance(np.array([1.0, 0.1, 3.0]), np.array([0.5, 0.5, 0.5]))
    assert c == pytest.approx([0.5, 0.1, -1.0])
    assert arena.size == (2.0, 1.0) and arena.centre == (1.0, 0.5)


def test_plan_command_compares_paths_before_driving(capsys):
    import json

    from labtool.cli import main

    assert main(["plan", "--json"]) == 0
    rows = {r["path"]: r for r in json.loads(capsys.readouterr().out)["paths"]}
    assert set(rows) == {"generic", "figure8", "circle", "square", "spin-and-line"}
    # A circle turns one way at one curvature: the parameters cannot be separated.
    assert rows["circle"]["ok"] is False and "turns both ways" in rows["circle"]["message"]
    assert rows["circle"]["crlb"] == dict.fromkeys(("r_right", "r_left", "wheelbase"))  # no bound, not 0.0
    assert rows["generic"]["ok"] and rows["figure8"]["ok"]
    assert rows["figure8"]["closure"] < 0.001  # closed loop
    # More data, smaller bound: the CRLB of a 4x longer generic run is about half.
    assert main(["plan", "--path", "generic", "--duration", "400", "--json"]) == 0
    long = json.loads(capsys.readouterr().out)["paths"][0]
    ratio = long["crlb"]["r_right"] / rows["generic"]["crlb"]["r_right"]
    assert 0.35 < ratio < 0.65
    # A path too big for the camera's view is refused, with exit 1 when asked about it alone.
    assert main(["plan", "--path", "square", "--side", "1.5"]) == 1
    assert "would leave the camera's view" in capsys.readouterr().err


# --------------------------------------------------------------------------- the path options, declared once


def test_run_plan_and_simulate_take_the_same_path_options_as_the_app():
    """One description of the choice: the same options, the same defaults, the same PathPlan."""
    from labtool.cli import build_parser
    from labtool.commands.path_options import path_plan_from
    from labtool.planning.choice import PathPlan
    from labtool.tui.choices import PathChoice

    parser = build_parser()
    given = ["--path", "square", "--side", "0.3", "--direction", "cw", "--speed", "0.06", "--seed", "4"]
    given += ["--duration", "50", "--radius", "0.12", "--bound", "0.3"]
    commands = {"run": ["run"], "simulate": ["simulate", "--out", "x"], "plan": ["plan"]}
    plans = {name: path_plan_from(parser.parse_args([*words, *given])) for name, words in commands.items()}
    expected = PathPlan(
        kind="square", duration=50.0, speed=0.06, radius=0.12, side=0.3, bound=0.3, direction="cw", seed=4
    )
    assert plans == dict.fromkeys(commands, expected)
    defaults = {name: path_plan_from(parser.parse_args(words)) for name, words in commands.items()}
    assert defaults == dict.fromkeys(commands, PathChoice())  # the app's form starts from the same
    with_validation = parser.parse_args(["run", "--validation-path", "circle", "--validation", "20"])
    assert path_plan_from(with_validation).validation_path == "circle"
    assert path_plan_from(with_validation).validation == 20.0


@pytest.mark.parametrize(
    ("option", "said"),
    [
        (("--duration", "0.5"), "the duration must be at least 1 s"),
        (("--speed", "0"), "the speed must be at least 0.005 m/s"),
        (("--radius", "nan"), "the radius must be at least 0.02 m"),
        # Past the ceiling a typo would plan gigabytes (1e9 s: 149 GiB) or overflow numpy.
        (("--duration", "1e9"), "the duration must be at most 7200 s"),
        (("--validation", "inf"), "the validation must be at most 7200 s"),
        (("--speed", "1e300"), "the speed must be at most 2 m/s"),
        (("--side", "1e300"), "the side must be at most 10 m"),
    ],
)
def test_a_path_number_out_of_range_is_refused_alike_by_every_command(option, said, tmp_path, capsys):
    from labtool.cli import main

    messages = set()
    commands = [["run"], ["simulate", "--out", str(tmp_path / "s")]]
    if option[0] != "--validation":  # plan predicts the identification alone
        commands.append(["plan"])
    for words in commands:
        assert main([*words, *option]) == 2
        messages.add(capsys.readouterr().err.strip())
    assert messages == {f"labtool: {said}"}  # one sentence, whichever command
    assert not (tmp_path / "s").exists()


def test_a_closed_path_whose_one_lap_outlasts_a_phase_is_refused_before_it_is_planned():
    from labtool.planning.paths import MAX_PHASE, make_path

    # Two 10 m circles at 5 mm/s: 25 133 s for one figure-eight, whatever duration is asked.
    with pytest.raises(BadInput, match=r"one lap of the figure8 path takes 25133 s .* raise the speed"):
        make_path("figure8", 10.0, PROFILE, speed=0.005, radius=10.0)
    # A duration at the ceiling is as many whole laps as fit: never past it.
    square = make_path("square", MAX_PHASE, PROFILE, side=0.3)
    assert MAX_PHASE - square.duration < square.duration / square.description["laps"]
    assert square.duration <= MAX_PHASE


def test_plan_predicts_the_path_run_drives(capsys):
    """`plan --path square` is the square `run --path square` drives: one way round unless asked."""
    import json

    from labtool.cli import build_parser, main
    from labtool.commands.path_options import path_plan_from

    for direction in ("ccw", "both"):
        words = ["--path", "square", "--side", "0.3", "--duration", "60", "--direction", direction]
        assert main(["plan", *words, "--json"]) == 0
        (row,) = json.loads(capsys.readouterr().out)["paths"]
        run_plan = path_plan_from(build_parser().parse_args(["run", *words]))
        schedule = run_plan.plans(PROFILE)[0].schedule
        assert row["duration"] == schedule.duration and row["peak_units"] == schedule.peak_units
        assert schedule.description["direction"] == direction


def test_plan_refuses_both_ways_for_a_path_that_goes_one_way(capsys):
    import json

    from labtool.cli import main

    assert main(["plan", "--direction", "both", "--json"]) == 0
    rows = {r["path"]: r for r in json.loads(capsys.readouterr().out)["paths"]}
    assert rows["square"]["refused"] is None
    assert "direction must be one of ccw, cw for circle" in rows["circle"]["refused"]
    assert main(["plan", "--path", "circle", "--direction", "both"]) == 2


# --------------------------------------------------------------------------- the bound of the model ml fits


def test_the_planned_bound_includes_the_marker_where_ml_would_fit_it(tmp_path):
    """On a square (straight sides and spins tell the marker's offset from the radii less well) the
    marker's three unknowns widen the bound; the bound plan predicts is then the one a simulated session
    on the same path realises (ml fits the marker there too), and the bound with the marker known is not.

    Measured: predicted 2.85 / 2.77 / 51.7 um, realised 2.54 / 2.54 / 49.6 um, marker known 1.45 / 2.12 /
    37.7 um (seed 0; seed 1 realised 2.66 / 2.65 / 51.4)."""
    from labtool.estimation import estimate_session
    from labtool.planning.bound import planned_bound
    from labtool.planning.choice import PathPlan
    from labtool.session.reader import load
    from labtool.simulation.sessions import SimulationConfig, simulate_session

    plan = PathPlan(kind="square", duration=100.0, validation=0.0, seed=0)
    (identification,) = plan.plans(PROFILE)
    bound = planned_bound([predict(identification.schedule, PROFILE)], PROFILE)
    assert bound.ok and bound.marker and bound.marker_note == ""
    names = ("r_right", "r_left", "wheelbase")
    for n in names:
        assert bound.std[n] > 1.2 * bound.std_marker_known[n]  # wider with the marker
    assert bound.std["r_right"] > 1.7 * bound.std_marker_known["r_right"]
    assert bound.marker_std["forward"] < 0.001 and bound.marker_std["yaw"] < math.radians(0.5)

    config = SimulationConfig(kind="square", duration=100.0, validation=0.0, seed=0)  # 2 mm, 1.5 deg
    data = load(simulate_session(tmp_path / "square", config))
    res = estimate_session(data, ["paper", "ml"], validation=False)
    assert res.estimates["ml"].marker is not None and res.estimates["ml"].marker.estimated
    realised = dict(zip(names, res.crlb.std, strict=True))
    for n in names:
        predicted = bound.std[n] / realised[n]
        known = bound.std_marker_known[n] / realised[n]
        assert 0.85 < predicted < 1.2, (n, predicted)
        assert abs(math.log(known)) > 2 * abs(math.log(predicted)), (n, known, predicted)


def test_plan_says_whether_ml_would_fit_the_marker_and_flags_a_session_too_short_for_slip(capsys):
    import json

    from labtool.cli import main
    from labtool.estimation.identifiability import SLIP_VISIBLE

    assert main(["plan", "--path", "square", "--duration", "30", "--json"]) == 0
    (short,) = json.loads(capsys.readouterr().out)["paths"]
    assert short["marker"]["estimated"] is True and short["seconds"] < SLIP_VISIBLE
    assert short["crlb"]["r_right"] > short["crlb_marker_known"]["r_right"]
    assert set(short["marker"]["crlb"]) == {"forward", "left", "yaw"}
    assert short["slip_visible"] is False
    (warning,) = short["warnings"]
    assert "too short for the residuals to show wheel slip" in warning and "drive a minute or more" in warning
    assert main(["plan", "--path", "square", "--duration", "30"]) == 0
    text = capsys.readouterr().out
    assert "warning: square: 27 s of camera poses is too short" in text and "fitted" in text
    # A minute and more: nothing to flag.
    assert main(["plan", "--path", "generic", "--duration", "60", "--json"]) == 0
    (minute,) = json.loads(capsys.readouterr().out)["paths"]
    assert minute["slip_visible"] is True and minute["warnings"] == []
    # Ten seconds of a generic path with a poor camera turn too little to tell the marker's offset.
    assert main(["plan", "--path", "generic", "--duration", "10", "--noise", "0.01,5", "--json"]) == 0
    (brief,) = json.loads(capsys.readouterr().out)["paths"]
    assert brief["ok"] and brief["marker"]["estimated"] is False
    assert brief["crlb"] == brief["crlb_marker_known"]  # the bound of the model ml would fit: without it
    assert "ml would assume the configured marker" in brief["marker"]["note"]
    assert len(brief["warnings"]) == 2


def test_plan_with_the_slip_a_session_measured_predicts_the_interval_ml_reports_with_it(tmp_path, capsys):
    """The plan's bound is that of ml's model with slip at the levels an earlier session estimated."""
    import json

    from labtool.cli import main

    folder = tmp_path / "slipping"
    args = ["simulate", "--out", str(folder), "--duration", "100", "--validation", "0", "--slip", "0.001"]
    assert main([*args, "--seed", "4"]) == 0
    capsys.readouterr()
    assert main(["estimate", str(folder), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["noise"]["slip_m_per_sqrt_m"] > 0.0005
    std = res["methods"]["ml"]["std"]
    plan_args = ["plan", "--path", "generic", "--duration", "100", "--json"]
    assert main([*plan_args, "--noise-from", str(folder)]) == 0
    plan = json.loads(capsys.readouterr().out)
    assert plan["slip_m_per_sqrt_m"] == res["noise"]["slip_m_per_sqrt_m"]
    (row,) = plan["paths"]
    for name in ("r_right", "r_left", "wheelbase"):
        assert 0.75 < row["crlb"][name] / std[name] < 1.3, (name, row["crlb"][name], std[name])
    assert main(["plan", "--path", "generic", "--duration", "100", "--json"]) == 0
    (white,) = json.loads(capsys.readouterr().out)["paths"]
    assert white["crlb"]["wheelbase"] < row["crlb"]["wheelbase"] / 4  # slip costs the wheelbase most
    assert main(["plan", "--noise-from", str(tmp_path)]) == 2
    assert "has no single-session noise estimate in results.json" in capsys.readouterr().err
