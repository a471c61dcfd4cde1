"""Robots and sessions as they come (issue 12's four findings, each as it was found).

1. A 43.7:1 gearbox behind a 64-count encoder has 2796.8 ticks per revolution: its session was
   refused ("robot.ticks_per_rev must be a positive integer").
2. The marker is not where the tracker was told: an unmodelled 5 mm lateral offset moved paper's
   parameters by +1.09 %, a 3 degree yaw all three by -0.14 %.
3. Only a Khepera II profile existed (the profiles' own tests are tests/test_profiles.py; here the
   other robots' sessions are simulated and estimated).
4. Sessions from other tools: the last pose printed at a phase's end with four decimals against a
   manifest's full float, an encoder gap while the robot rests, a robot lifted while its wheels stand.
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from labtool.estimation import estimate_session
from labtool.estimation.methods import endpoints, paper
from labtool.estimation.preparation import prepare_tracks
from labtool.estimation.preparation.wheels import angles_from_counts
from labtool.kinematics.marker import MarkerMount
from labtool.kinematics.profiles import load_profile, profile_toml
from labtool.session.reader import load
from labtool.simulation.core import LabConfig
from labtool.simulation.segments import endpoint_session
from labtool.simulation.sessions import SimulationConfig, simulate_session
from labtool.simulation.spoil import rewrite_csv

Rows = list[list[str]]


def _gearbox_profile(tmp_path: Path, ticks: float) -> Path:
    """The Khepera's profile with another encoder: what a user writes for a geared robot."""
    import dataclasses

    path = tmp_path / f"geared-{ticks}.toml"
    profile = dataclasses.replace(load_profile("khepera2"), ticks_per_rev=ticks, model="geared")
    path.write_text(profile_toml(profile))
    return path


# --------------------------------------------------------------------------- 1. real ticks per revolution


def test_a_session_at_2796_8_ticks_per_revolution_is_read_and_estimated(tmp_path: Path) -> None:
    """The gearbox's 64 x 43.7 = 2796.8 counts: recorded as such, read back, and the truth recovered."""
    profile = _gearbox_profile(tmp_path, 2796.8)
    folder = simulate_session(
        tmp_path / "geared", SimulationConfig(duration=60, validation=20, seed=3, profile=str(profile))
    )
    assert json.loads((folder / "session.json").read_text())["robot"]["ticks_per_rev"] == 2796.8
    data = load(folder)
    assert data.ticks_per_rev == 2796.8
    res = estimate_session(data)
    assert res.ok
    ml = res.estimates["ml"]
    truth = data.truth.as_array()
    assert np.all(np.abs(ml.params.as_array() - truth) < 4 * ml.std)


def test_2796_8_ticks_give_the_estimate_at_2797_scaled(tmp_path: Path) -> None:
    """The same counts read at 2796.8 instead of 2797 ticks: every wheel angle is 2797/2796.8 larger,
    so the radii come out 2796.8/2797 smaller and the wheelbase (a ratio of radius to turn) the same."""
    folder = simulate_session(
        tmp_path / "at2797",
        SimulationConfig(duration=60, validation=0, seed=4, profile=str(_gearbox_profile(tmp_path, 2797))),
    )
    other = tmp_path / "at2796.8"
    shutil.copytree(folder, other)
    manifest = json.loads((other / "session.json").read_text())
    manifest["robot"]["ticks_per_rev"] = 2796.8
    (other / "session.json").write_text(json.dumps(manifest))
    a = estimate_session(load(folder), ["ml", "paper"], validation=False)
    b = estimate_session(load(other), ["ml", "paper"], validation=False)
    scale = 2796.8 / 2797
    for name in ("ml", "paper"):
        pa, pb = a.estimates[name].params, b.estimates[name].params
        assert pb.r_right == pytest.approx(pa.r_right * scale, rel=2e-7), name
        assert pb.r_left == pytest.approx(pa.r_left * scale, rel=2e-7), name
        assert pb.wheelbase == pytest.approx(pa.wheelbase, rel=2e-7), name


# --------------------------------------------------------------------------- 2. the marker on the robot


def _tracks(data):
    wheels = angles_from_counts(data.encoders, data.ticks_per_rev)
    return prepare_tracks(data, [data.phase("identification")], wheels)


@pytest.fixture(scope="module")
def off_marker(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, MarkerMount]:
    """5 mm to the left of the axle, 7 mm ahead, turned 3 degrees: the tracker was told it is centred."""
    mount = MarkerMount(0.04, 0.007, 0.005, math.radians(3.0))
    folder = simulate_session(
        tmp_path_factory.mktemp("marker") / "off",
        SimulationConfig(duration=100, validation=30, seed=7, marker=mount),
    )
    return folder, mount


def test_an_unmodelled_marker_offset_moved_paper_by_a_percent_and_now_it_does_not(off_marker) -> None:
    folder, _ = off_marker
    data = load(folder)
    ts = _tracks(data)
    truth = data.truth.as_array()
    assumed = paper.estimate(ts, marker=False)
    off = np.abs(assumed.params.as_array() - truth)
    assert np.all(off[:2] > 3 * assumed.std[:2]) and np.all(off / truth > 0.003)  # the issue: +1.09 %
    fitted = paper.estimate(ts)
    assert fitted.marker is not None and fitted.marker.estimated
    assert np.all(np.abs(fitted.params.as_array() - truth) < 4 * fitted.std)


def test_ml_recovers_the_marker_pose_and_the_parameters(off_marker) -> None:
    folder, mount = off_marker
    data = load(folder)
    res = estimate_session(data)
    assert res.ok and res.identifiability.marker is True
    ml = res.estimates["ml"]
    truth = data.truth.as_array()
    assert np.all(np.abs(ml.params.as_array() - truth) < 4 * ml.std)
    got = res.to_json()["methods"]["ml"]["marker"]
    assert got["estimated"] is True
    assert got["forward"] == pytest.approx(mount.forward, abs=max(4 * got["std"]["forward"], 3e-4))
    assert got["left"] == pytest.approx(mount.left, abs=max(4 * got["std"]["left"], 3e-4))
    assert got["yaw"] == pytest.approx(mount.yaw, abs=max(4 * got["std"]["yaw"], math.radians(0.2)))
    assert set(got["std"]) == {"forward", "left", "yaw"} and set(got["crlb"]) == {"forward", "left", "yaw"}
    # The validation compares odometry, not the marker's offset: ml's error is the camera's noise.
    assert res.validation["ml"].summary()["pos_rms"] < 0.006


def test_a_path_that_cannot_identify_the_marker_says_so_and_assumes_the_configured_one(tmp_path) -> None:
    """A spin and a straight line turn, but 20 s leave the marker's offset unknown to ± 1 mm."""
    from labtool.estimation.methods import ml

    folder = simulate_session(
        tmp_path / "short",
        SimulationConfig(kind="spin-and-line", duration=20, validation=0, seed=2, sigma_xy=0.02),
    )
    data = load(folder)
    ts = _tracks(data)
    est = ml.estimate(ts, paper.estimate(ts, marker=False))
    assert est.marker is not None and not est.marker.estimated
    assert "ml assumes the configured marker" in est.marker.note
    res = estimate_session(data)
    assert res.ok and res.identifiability.marker is False
    assert "assumes the configured marker" in res.identifiability.message
    assert res.to_json()["methods"]["ml"]["marker"]["std"] is None


# --------------------------------------------------------------------------- 3. other robots


@pytest.mark.parametrize("name", ["epuck", "turtlebot3_burger"])
def test_robots_without_a_driver_are_simulated_and_estimated(tmp_path: Path, name: str) -> None:
    data = load(simulate_session(tmp_path / name, SimulationConfig(duration=60, validation=0, profile=name)))
    profile = load_profile(name)
    assert data.manifest["robot"]["model"] == name and data.ticks_per_rev == profile.ticks_per_rev
    res = estimate_session(data)
    assert res.ok
    ml = res.estimates["ml"]
    assert np.all(np.abs(ml.params.as_array() - data.truth.as_array()) < 4 * ml.std)


# --------------------------------------------------------------------------- 4. sessions from other tools


def _endpoints(tmp_path: Path, name: str, rest: float = 1.5, seed: int = 5) -> Path:
    return endpoint_session(tmp_path / name, LabConfig(seed=seed), motions=10, rest=rest)


def _phases(folder: Path) -> list[dict]:
    return json.loads((folder / "session.json").read_text())["phases"]


def _endpoint_estimate(folder: Path):
    data = load(folder)
    wheels = angles_from_counts(data.encoders, data.ticks_per_rev)
    return endpoints.estimate(data, wheels, list(data.phases_named("trajectory")))


def test_a_pose_printed_at_a_phase_end_with_four_decimals_counts_as_at_it(tmp_path: Path) -> None:
    """159.1000 in poses.csv, 159.100000000002 in session.json: "no camera pose after the motion"."""
    folder = _endpoints(tmp_path, "four-decimals")
    phases = _phases(folder)
    end = phases[-1]["t1"]
    manifest = json.loads((folder / "session.json").read_text())
    manifest["phases"][-1]["t1"] = end + 2e-12  # the other tool's float
    (folder / "session.json").write_text(json.dumps(manifest))

    def edit(h: list[str], rows: Rows) -> tuple[list[str], Rows]:
        it = h.index("t")
        # The other tool's poses.csv: four decimals, and the session's last pose at the motion's end.
        after = [r for r in rows if float(r[it]) > end and r[h.index("status")] == "ok"]
        kept = [r for r in rows if float(r[it]) <= end] + [after[0]]
        kept[-1][it] = f"{end:.4f}"
        for r in kept:
            r[it] = f"{float(r[it]):.4f}"
        return h, kept

    rewrite_csv(folder, "poses.csv", edit)
    data = load(folder)
    assert data.poses.t[-1] < data.phases[-1].t1  # as written: outside the phase by 2e-12 s
    est = _endpoint_estimate(folder)
    assert est.diagnostics["motions"] == 10
    assert np.all(np.abs(est.params.as_array() / data.truth.as_array() - 1) < 0.02)


def _carried(folder: Path, gap_after: int) -> tuple[float, float]:
    """No encoder readings in the rest after motion `gap_after` (the robot carried back, the logger
    off): the counts are the same on both sides; and every later pose moved as the robot was."""
    phases = [p for p in _phases(folder) if p["name"] == "trajectory"]
    t0, t1 = phases[gap_after]["t1"] + 0.3, phases[gap_after + 1]["t0"] - 0.05
    half = 0.5 * (phases[gap_after]["t1"] + phases[gap_after + 1]["t0"])

    def drop(h: list[str], rows: Rows) -> tuple[list[str], Rows]:
        it = h.index("t")
        return h, [r for r in rows if not t0 < float(r[it]) < t1]

    def carry(h: list[str], rows: Rows) -> tuple[list[str], Rows]:
        it, ix, iy, ith = h.index("t"), h.index("x"), h.index("y"), h.index("theta")
        c, s = math.cos(0.6), math.sin(0.6)
        for r in rows:
            if float(r[it]) > half and r[ix]:
                x, y = float(r[ix]), float(r[iy])
                r[ix], r[iy] = f"{c * x - s * y + 0.3:.6f}", f"{s * x + c * y - 0.2:.6f}"
                r[ith] = f"{float(r[ith]) + 0.6:.6f}"
        return h, rows

    rewrite_csv(folder, "encoders.csv", drop)
    rewrite_csv(folder, "poses.csv", carry)
    return t0, t1


def test_an_encoder_gap_while_the_counts_stand_still_is_rest_with_a_warning(tmp_path: Path) -> None:
    """Refused before: "the encoders do not cover the pose"."""
    clean = _endpoint_estimate(_endpoints(tmp_path, "clean", rest=4.0))
    folder = _endpoints(tmp_path, "carried", rest=4.0)
    t0, t1 = _carried(folder, 4)
    data = load(folder)
    assert np.max(np.diff(data.encoders.t)) > t1 - t0 - 0.2  # the gap is there, 3.6 s
    est = _endpoint_estimate(folder)
    assert any("counts stood still across the gap: taken as rest" in w for w in est.diagnostics["warnings"])
    # The motions are the same motions, carried elsewhere: the same estimate.
    assert np.allclose(est.params.as_array(), clean.params.as_array(), rtol=1e-3)
    res = estimate_session(data)
    assert res.ok and any("taken as rest" in w for w in res.warnings)


def test_rest_poses_that_disagree_keep_the_group_nearest_the_motion(tmp_path: Path) -> None:
    """The robot lifted 0.7 m before a motion, wheels still: averaged into one pose before."""
    folder = _endpoints(tmp_path, "lifted")
    clean = _endpoint_estimate(folder)
    start = [p for p in _phases(folder) if p["name"] == "trajectory"][3]["t0"]

    def lift(h: list[str], rows: Rows) -> tuple[list[str], Rows]:
        it, ix = h.index("t"), h.index("x")
        for r in rows:
            if start - 1.0 <= float(r[it]) <= start - 0.5 and r[ix]:
                r[ix] = f"{float(r[ix]) + 0.7:.6f}"
        return h, rows

    rewrite_csv(folder, "poses.csv", lift)
    est = _endpoint_estimate(folder)
    note = [w for w in est.diagnostics["warnings"] if "while its wheels stood still" in w]
    assert note and "move 0.700 m" in note[0]
    assert np.allclose(est.params.as_array(), clean.params.as_array(), rtol=2e-3)
