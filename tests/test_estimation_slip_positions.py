"""The model with wheel slip on positions without a heading (a UWB tag, a total station, one LED):
pose factors of x and y only, each pose's heading latent, the marker a point.

Checked against known truth: without slip its bound is the white-noise positions model's; on a
simulated session that slips, ml fits it, recovers the parameters within their std and the slip within
a factor, and writes that model's noise and bound into results.json; `labtool plan --reference
positions --slip` gives its bound, wider than without slip."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from slip_system import assert_banded_is_dense, dense_normal

from labtool.cli import main
from labtool.estimation.crlb import cramer_rao
from labtool.estimation.preparation import prepare
from labtool.estimation.slip import MODEL_POSITIONS
from labtool.estimation.slip.factors import Noise, linearise, odometry, track_data
from labtool.estimation.slip.fit import MIN_SLIP, bound, start_poses
from labtool.estimation.slip.solver import FixedGeometry, TrackSystem
from labtool.export.odometry_noise import MODEL_SOURCE, OdometryNoise, odometry_noise
from labtool.kinematics.params import Params
from labtool.session.reader import load
from labtool.session.results import read_results
from labtool.simulation.references import POSITIONS_NOISE, POSITIONS_PERIOD
from labtool.simulation.sessions import SimulationConfig, simulate_session

TRUE = Params(0.0335, 0.0327, 0.163)  # a TurtleBot3 Burger 1.5 %, 0.9 % and 1.9 % off nominal
SLIP = 0.001  # m per root metre rolled


@pytest.fixture(scope="module")
def slipping(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """100 s of the generic path seen by a positioning system (5 Hz, 2 mm, no heading), the wheels
    slipping 1 mm per root metre rolled."""
    cfg = SimulationConfig(
        duration=100.0,
        validation=0.0,
        seed=2,
        true=TRUE,
        profile="turtlebot3_burger",
        reference="positions",
        camera_period=POSITIONS_PERIOD,
        slip=SLIP,
    )
    return simulate_session(tmp_path_factory.mktemp("positions_slip") / "p", cfg)


def test_without_slip_the_bound_is_the_white_positions_models(slipping: Path) -> None:
    """With the slip at its floor every pose is the dead reckoning's, so the model with slip is the
    white-noise positions model (one start heading per track): their bounds agree, with the point's
    offset estimated or not; at 1 mm per root metre the bound is wider."""
    tracks = prepare(load(slipping)).counts.tracks
    for marker in (None, (0.0, 0.0, 0.0)):
        white = cramer_rao(tracks, TRUE, POSITIONS_NOISE, 1.0, marker=marker).std
        floor = np.sqrt(np.diag(bound(tracks, TRUE, Noise(POSITIONS_NOISE, 1.0, MIN_SLIP, MIN_SLIP), marker)))
        slip = np.sqrt(np.diag(bound(tracks, TRUE, Noise(POSITIONS_NOISE, 1.0, SLIP**2, MIN_SLIP), marker)))
        assert np.allclose(floor, white, rtol=1e-3)
        assert np.all(slip > 1.3 * white)


def test_the_heading_noise_is_no_noise_level_of_positions(slipping: Path) -> None:
    """No factor has a heading row: the likelihood is the same at any sigma_theta, and the search's
    reweighting is the rebuilt system's."""
    d = track_data(prepare(load(slipping)).counts.tracks[0].cut(slice(0, 200)))
    assert not d.heading
    o = odometry(d, TRUE)
    poses = start_poses(d, TRUE, (0.0, 0.0, 0.0)) + 0.0005
    lin = linearise(d, o, poses, (0.0, 0.0, 0.0), Noise(0.002, 1.0, 1e-6, MIN_SLIP))
    frozen = FixedGeometry(lin, o)
    values = []
    for sigma_theta in (0.01, 1.0):
        noise = Noise(0.0025, sigma_theta, 2e-6, MIN_SLIP)
        rebuilt = TrackSystem.build(lin.reweighted(o, noise), marker=None).profiled_neg2_log_likelihood()
        assert frozen.neg2_log_likelihood(noise) == pytest.approx(rebuilt, abs=1e-6)
        values.append(rebuilt)
    assert values[0] == pytest.approx(values[1], abs=1e-9)


def test_ml_fits_the_model_with_slip_to_positions_and_results_json_carries_it(
    slipping: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The parameters within 3 of their std of the truth, the slip within a factor 1.5, the std that
    model's bound at the estimate (not the white fit's, which it exceeds), no heading noise reported,
    and the point's offset with no yaw."""
    assert main(["estimate", str(slipping)]) == 0
    capsys.readouterr()
    results = read_results(slipping)
    assert results is not None
    ml, noise, crlb = results["methods"]["ml"], results["noise"], results["crlb"]
    names = ("r_right", "r_left", "wheelbase")
    z = np.array([(ml[n] - getattr(TRUE, n)) / ml["std"][n] for n in names])
    assert np.all(np.abs(z) < 3.0), z
    assert noise["model"] == MODEL_POSITIONS and crlb["model"] == MODEL_POSITIONS
    assert SLIP / 1.5 < noise["slip_m_per_sqrt_m"] < SLIP * 1.5
    assert noise["sigma_theta"] is None and 0.0018 < noise["sigma_xy"] < 0.0022
    assert np.allclose([crlb[n] for n in names], [ml["std"][n] for n in names], rtol=1e-6)
    said = json.dumps(results)
    assert "refitted with the wheels' slip" in said and "not built for positions" not in said
    marker = ml["marker"]
    assert marker["estimated"] and marker["correction"]["yaw"] == 0.0
    # plan takes that noise and slip for positions (it refused a session of positions with slip)
    args = ["plan", "--reference", "positions", "--noise-from", str(slipping), "--path", "generic", "--json"]
    assert main(args) == 0
    planned = json.loads(capsys.readouterr().out)
    assert planned["slip_m_per_sqrt_m"] == noise["slip_m_per_sqrt_m"] and planned["paths"][0]["ok"]
    # The ROS export's covariances from that slip (positions measure no heading noise, so without the
    # model there was nothing to take them from).
    exported = odometry_noise(results, load(slipping))
    assert isinstance(exported, OdometryNoise) and exported.source == MODEL_SOURCE
    assert exported.slip == noise["slip_m_per_sqrt_m"]


def test_plan_gives_the_bound_of_positions_with_slip(capsys: pytest.CaptureFixture[str]) -> None:
    """--reference positions --slip: the bound of the model with slip, finite and wider than the white
    one for every parameter (it was refused before the model took positions)."""
    args = ["plan", "--reference", "positions", "--json", "--duration", "60", "--path", "generic"]
    assert main(args) == 0
    white = json.loads(capsys.readouterr().out)["paths"][0]["crlb"]
    assert main([*args, "--slip", "0.001"]) == 0
    out = json.loads(capsys.readouterr().out)
    slip = out["paths"][0]["crlb"]
    assert out["slip_m_per_sqrt_m"] == 0.001 and out["paths"][0]["ok"]
    for name in ("r_right", "r_left", "wheelbase"):
        assert np.isfinite(slip[name]) and slip[name] > 1.2 * white[name], (name, slip[name], white[name])


def test_the_banded_normal_equations_of_positions_are_the_dense_ones(slipping: Path) -> None:
    """The band, the point's two marker columns and the globals' part against J'WJ written out from
    the Jacobians, the heading rows weighted nought; and the point's columns against finite differences."""
    d = track_data(prepare(load(slipping)).counts.tracks[0].cut(slice(0, 30)))
    marker = (0.004, -0.003, 0.0)
    noise = Noise(POSITIONS_NOISE, 1.0, 1e-6, MIN_SLIP)
    o = odometry(d, TRUE)
    poses = start_poses(d, TRUE, marker) + 0.001
    lin = linearise(d, o, poses, marker, noise)
    assert lin.M.shape[2] == 2 and lin.rw[2] == 0.0 and np.all(lin.r[:, 2] == 0.0)
    sy = TrackSystem.build(lin, marker=True)
    # The dense J'WJ with the factors' weights: x and y over the positions' noise, the heading nought.
    assert np.allclose(lin.rw, [POSITIONS_NOISE**-2, POSITIONS_NOISE**-2, 0.0], rtol=1e-12)
    H, b = dense_normal(lin, marker=True)
    assert H.shape[0] == 3 * len(d) + 5  # the radii and wheelbase, and the point's two columns
    assert_banded_is_dense(sy, H, b)
    h = 1e-7
    for col in (0, 1):
        moved = list(marker)
        moved[col] += h
        lin2 = linearise(d, o, poses, (moved[0], moved[1], moved[2]), noise)
        assert np.allclose((lin2.r[:, :2] - lin.r[:, :2]) / h, lin.M[:, :2, col], atol=1e-5)
