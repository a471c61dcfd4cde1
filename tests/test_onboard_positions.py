"""Positions without a heading (issue 23): UWB anchors, a total station, one LED.

ml fits the positions alone, each track's start heading a nuisance; paper, four_param and rls need a
heading and say so in `not_run`; identifiability asks for turning in words (exit 5); the bound is that
of the positions-only model, checked here against a Fisher information built by finite differences of
the simulator-independent odometry (`kinematics.odometry`), and `labtool plan --reference positions`
gives it before driving.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
from estimation_cases import single_phase

from labtool.cli import main
from labtool.estimation import estimate_session
from labtool.estimation.crlb import cramer_rao
from labtool.estimation.preparation import prepare
from labtool.export.report import phase_trajectories, render_report
from labtool.kinematics.odometry import dead_reckon
from labtool.kinematics.params import Params
from labtool.session.reader import load
from labtool.session.results import read_results
from labtool.simulation.references import POSITIONS_NOISE, POSITIONS_PERIOD
from labtool.simulation.segments import straight
from labtool.simulation.sessions import SimulationConfig, simulate_session


@pytest.fixture(scope="module")
def positions(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """60 s of the generic path seen by a positioning system: 5 Hz, 2 mm, no heading."""
    cfg = SimulationConfig(
        duration=60.0, validation=20.0, seed=3, reference="positions", camera_period=POSITIONS_PERIOD
    )
    return simulate_session(tmp_path_factory.mktemp("positions") / "p", cfg)


def _run(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    rc = main(list(args))
    out, err = capsys.readouterr()
    return rc, out, err


def test_ml_recovers_the_truth_from_positions_alone_and_says_what_did_not_run(
    positions: Path, capsys
) -> None:
    rc, _, err = _run(capsys, "estimate", str(positions))
    assert rc == 0 and "Traceback" not in err, err
    res = read_results(positions)  # what a fresh reader of the folder finds
    assert res is not None and res["ok"] and res["default"] == "ml"
    assert set(res["methods"]) == {"ml"}
    assert set(res["not_run"]) == {"paper", "four_param", "rls"}
    assert "heading" in res["not_run"]["paper"] and "step 1" in res["not_run"]["paper"]
    assert any("paper did not run" in w for w in res["warnings"]), res["warnings"]
    ml = res["methods"]["ml"]
    truth = load(positions).truth
    z = [(ml[n] - getattr(truth, n)) / ml["std"][n] for n in ("r_right", "r_left", "wheelbase")]
    assert np.all(np.abs(z) < 3.5), z
    assert ml["diagnostics"]["model"] == "white position noise, no heading"
    assert ml["sigma_theta"] is None and 0.0017 < ml["sigma_xy"] < 0.0023  # true 2 mm
    assert res["crlb"]["sigma_theta"] is None and res["crlb"]["model"] == ml["diagnostics"]["model"]
    ratio = [ml["std"][n] / res["crlb"][n] for n in ("r_right", "r_left", "wheelbase")]
    assert np.allclose(ratio, 1.0, atol=0.05), ratio
    if ml["marker"]["estimated"]:  # the point's offset; a point has no yaw
        assert ml["marker"]["yaw"] is None and ml["marker"]["std"]["yaw"] is None
    val = res["validation"]["ml"]
    assert val["heading_rms"] is None and val["pos_rms"] < 0.01 < res["validation"]["nominal"]["pos_rms"]
    assert res["validation_marker"]["yaw"] is None
    # validate reads the point's pose back from results.json and agrees, without a yaw to name.
    given = ",".join(repr(ml[n]) for n in ("r_right", "r_left", "wheelbase"))
    rc, out, err = _run(capsys, "validate", str(positions), "--params", given, "--json")
    assert rc == 0, err
    checked = json.loads(out, parse_constant=lambda c: pytest.fail(f"{c} in validate --json"))
    assert checked["validation_marker"]["yaw"] is None, checked["validation_marker"]
    assert checked["validation"]["given"] == pytest.approx(val, rel=1e-9)  # headings: None in both
    rc, out, err = _run(capsys, "validate", str(positions), "--params", given)
    assert rc == 0 and "a point: no yaw" in out and "yaw 0.00" not in out, out


def test_a_method_that_needs_a_heading_is_refused_in_one_line(positions: Path, capsys) -> None:
    rc, _, err = _run(capsys, "estimate", str(positions), "--method", "paper", "--no-write")
    assert rc == 2 and err.count("\n") == 1, err
    assert "needs a heading" in err and "--method ml" in err


def test_a_straight_line_of_positions_is_refused_with_the_turning_sentence(tmp_path: Path, capsys) -> None:
    folder = single_phase(tmp_path / "line", straight(20.0), reference="positions", camera_period=0.2)
    for extra in ([], ["--method", "ml"]):
        rc, out, err = _run(capsys, "estimate", str(folder), "--json", "--no-write", *extra)
        obj = json.loads(out)
        message = obj["identifiability"]["message"]
        assert rc == 5 and obj["ok"] is False and obj["methods"] == {}, (rc, err)
        assert "never turned" in message and "add turns in both directions" in message, message
        assert err.splitlines()[-1] == f"labtool: {message}" and "Traceback" not in err


def _numeric_bound(folder: Path, params: Params, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """The positions-only bound by brute force, and cramer_rao's, on the same tracks.

    Each track is dead-reckoned over its encoder readings and camera times together (wheel angles
    interpolated at the camera times) from a start pose (x0, y0, theta0) at its first reading; the
    Jacobian of the positions at the camera times in (r_right, r_left, wheelbase, and every track's
    start pose) is taken by central differences, and the inverse of J^T J / sigma^2 is the bound.
    """
    tracks = prepare(load(folder)).counts.tracks
    grids = []
    for t in tracks:
        nodes = np.union1d(t.enc_t, t.t)
        at = np.searchsorted(nodes, t.t)
        grids.append((np.interp(nodes, t.enc_t, t.enc_r), np.interp(nodes, t.enc_t, t.enc_l), at))

    def positions(p: np.ndarray) -> np.ndarray:
        out = []
        for i, (phi_r, phi_l, at) in enumerate(grids):
            x0, y0, th0 = p[3 + 3 * i : 6 + 3 * i]
            x, y, _ = dead_reckon(theta_right=phi_r, theta_left=phi_l, params=Params(*p[:3]))
            c, s = math.cos(th0), math.sin(th0)
            out += [x0 + c * x[at] - s * y[at], y0 + s * x[at] + c * y[at]]
        return np.concatenate(out)

    p0 = np.concatenate([params.as_array(), np.zeros(3 * len(tracks))])
    steps = np.concatenate([1e-7 * params.as_array(), np.tile([1e-5, 1e-5, 1e-6], len(tracks))])
    columns = zip(steps, np.eye(p0.size), strict=True)
    J = np.column_stack([(positions(p0 + h * e) - positions(p0 - h * e)) / (2 * h) for h, e in columns])
    numeric = np.linalg.inv(J.T @ J / sigma**2)[:3, :3]
    return numeric, cramer_rao(tracks, params, sigma, 1.0).cov


def test_the_bound_of_positions_is_the_right_size(positions: Path) -> None:
    truth = load(positions).truth
    numeric, analytic = _numeric_bound(positions, truth, POSITIONS_NOISE)
    assert np.allclose(np.sqrt(np.diag(analytic)), np.sqrt(np.diag(numeric)), rtol=0.01), (analytic, numeric)
    assert np.allclose(analytic, numeric, rtol=0.02, atol=1e-3 * np.abs(numeric).max())


def test_plan_gives_the_bound_of_positions_and_refuses_a_circle(capsys) -> None:
    rc, out, _ = _run(capsys, "plan", "--reference", "positions", "--json", "--duration", "60")
    assert rc == 0
    rows = {r["path"]: r for r in json.loads(out)["paths"]}
    rc, out, _ = _run(capsys, "plan", "--json", "--duration", "60")
    camera = {r["path"]: r for r in json.loads(out)["paths"]}
    generic, circle = rows["generic"], rows["circle"]
    assert generic["ok"] and circle["ok"] is False and "single curvature" in circle["message"]
    # Positions at 5 Hz without a heading know less than a camera at 20 Hz with one, per parameter.
    for name in ("r_right", "r_left", "wheelbase"):
        assert generic["crlb"][name] > camera["generic"]["crlb"][name]
    assert generic["marker"]["crlb"]["yaw"] is None  # a point


def test_plan_takes_the_noise_of_a_session_of_positions(positions: Path, capsys) -> None:
    _run(capsys, "estimate", str(positions))  # results.json with the noise it measured
    rc, out, _ = _run(capsys, "plan", "--reference", "positions", "--noise-from", str(positions), "--json")
    assert rc == 0 and 0.0017 < json.loads(out)["noise"][0] < 0.0023
    rc, _, err = _run(capsys, "plan", "--noise-from", str(positions), "--path", "generic")
    assert rc == 2 and "no heading" in err and "--reference positions" in err


def test_two_sessions_of_positions_pool(positions: Path, tmp_path: Path, capsys) -> None:
    """The pooled fit carries each session's point (no yaw) and judges identifiability on positions."""
    cfg = SimulationConfig(duration=40.0, validation=10.0, seed=8, reference="positions", camera_period=0.2)
    other = simulate_session(tmp_path / "q", cfg)
    rc, out, err = _run(capsys, "estimate", str(positions), str(other), "--json")
    assert rc == 0 and "Traceback" not in err, err
    obj = json.loads(out)
    ml, truth = obj["methods"]["ml"], load(other).truth
    z = [(ml[n] - getattr(truth, n)) / ml["std"][n] for n in ("r_right", "r_left", "wheelbase")]
    assert np.all(np.abs(z) < 3.5), z
    assert all(m["yaw"] is None for m in ml["marker"].values())
    assert 5 < obj["identifiability"]["condition"] < 75


def test_the_report_draws_the_odometry_of_positions_as_the_validation_starts_it(positions: Path) -> None:
    """The report's trajectories (and the CSV export's) start from the pose the validation aligns on,
    not the first pose, whose heading a positioning system does not give: the calibrated odometry
    is there, finite, and as far from the positions as the validation says. The words are the pose
    source's, and the marker line the validation used is printed."""
    data = load(positions)
    res = estimate_session(data)
    ml = res.estimates["ml"].params
    tr = phase_trajectories(data, data.phase("validation"), {"nominal": data.nominal, "ml": ml})
    assert tr is not None and np.isnan(tr.camera[:, 2]).all()
    for name, odo in tr.odometry.items():
        assert np.isfinite(odo).all(), name
    rms = {
        name: float(np.sqrt(np.mean(np.sum((odo[:, :2] - tr.camera[:, :2]) ** 2, axis=1))))
        for name, odo in tr.odometry.items()
    }
    assert res.validation is not None
    assert rms["ml"] == pytest.approx(res.validation["ml"].summary()["pos_rms"], abs=5e-4)  # 3.3 mm
    assert rms["nominal"] > 10 * rms["ml"]
    page = render_report(data, res)
    text = re.sub(r"base64,[^']*", "", page)
    assert "<figcaption>Trajectory: positioning system against odometry" in text
    assert "camera" not in text.lower()
    assert re.search(r"<p>validated with the marker pose forward -?\d+\.\d mm, left -?\d+\.\d mm, a point: "
                     r"no yaw \(ml&#x27;s fit\)</p>", text)  # fmt: skip


def test_the_ros_export_of_positions_says_why_it_sets_no_covariance(positions: Path, capsys) -> None:
    """Positions give no heading noise, from which the slip is measured: the comment says so, and not
    that the session lacks the validation it has."""
    rc, out, err = _run(capsys, "export", str(positions), "--format", "ros-yaml", "--out", "-")
    assert rc == 0, err
    comment = " ".join(line.strip(" #") for line in out.splitlines() if line.strip().startswith("#"))
    assert "are not set: the positioning system's poses have no heading" in comment
    assert "cannot be measured from positions" in comment and "no validation" not in comment
    assert "camera" not in out


def test_a_yaw_given_for_a_point_is_said_to_be_ignored(positions: Path, capsys) -> None:
    truth = load(positions).truth
    given = ",".join(repr(getattr(truth, n)) for n in ("r_right", "r_left", "wheelbase"))
    runs = {}
    for pose in ("0.01,0,30", "0.01,0"):
        args = ("--params", given, "--marker-pose", pose, "--json")
        rc, out, err = _run(capsys, "validate", str(positions), *args)
        assert rc == 0, err
        runs[pose] = json.loads(out)
    with_yaw, without = runs["0.01,0,30"], runs["0.01,0"]
    assert with_yaw["validation"] == without["validation"]  # the yaw changed nothing
    assert with_yaw["validation_marker"]["yaw"] is None
    assert "its yaw of 30.00 deg is ignored" in with_yaw["validation_marker"]["note"]
    assert "note" not in without["validation_marker"]
    rc, out, _ = _run(capsys, "validate", str(positions), "--params", given, "--marker-pose", "0.01,0,30")
    assert rc == 0
    assert "a point: no yaw (given with --marker-pose: its yaw of 30.00 deg is ignored" in out
