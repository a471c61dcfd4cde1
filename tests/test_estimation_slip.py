"""The model with wheel slip (labtool/estimation/slip): its normal equations, its likelihood, and what it
recovers from data made by it, by the simulator, and without slip."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from slip_system import assert_banded_is_dense, dense_normal

from labtool.estimation import estimate_session
from labtool.estimation.methods import ml, paper
from labtool.estimation.pooling import estimate_sessions, inverse_covariance_mean
from labtool.estimation.preparation import prepare_tracks
from labtool.estimation.preparation.wheels import angles_from_counts
from labtool.estimation.result import Estimate
from labtool.estimation.slip import MODEL
from labtool.estimation.slip.factors import Noise, linearise, odometry, track_data
from labtool.estimation.slip.fit import MIN_SLIP, bound, fit, start_poses
from labtool.estimation.slip.solver import FixedGeometry, TrackSystem
from labtool.estimation.tracks import Track, TrackSet
from labtool.kinematics.params import Params
from labtool.session.reader import load
from labtool.simulation.sessions import SimulationConfig, simulate_session

TRUE = Params(0.00795, 0.00803, 0.0542)
SIGMA_XY, SIGMA_TH = 0.002, math.radians(1.5)


def _trackset(folder: Path) -> TrackSet:
    data = load(folder)
    return prepare_tracks(
        data, [data.phase("identification")], angles_from_counts(data.encoders, data.ticks_per_rev)
    )


@pytest.fixture(scope="module")
def clean(tmp_path_factory: pytest.TempPathFactory) -> TrackSet:
    folder = tmp_path_factory.mktemp("clean") / "s"
    return _trackset(
        simulate_session(folder, SimulationConfig(duration=100, validation=0, seed=2, true=TRUE))
    )


def _made_by_the_model(ts: TrackSet, slip: float, seed: int) -> list[Track]:
    """The session's encoders and times, with camera poses drawn from the model itself: each camera
    interval's relative motion is the encoders' plus each wheel's random walk (variance slip^2 per
    metre it rolled), the camera white (2 mm, 1.5 deg)."""
    rng = np.random.default_rng(seed)
    out = []
    for t in ts.tracks:
        d = track_data(t)
        o = odometry(d, TRUE)
        walk_r = rng.standard_normal(o.travel_r.size) * slip * np.sqrt(o.travel_r)
        walk_l = rng.standard_normal(o.travel_l.size) * slip * np.sqrt(o.travel_l)
        forward = o.mu[:, 0] + 0.5 * (walk_r + walk_l)
        turn = o.mu[:, 2] + (walk_r - walk_l) / TRUE.wheelbase
        x, y, th = [t.x[0]], [t.y[0]], [t.theta[0]]
        for k in range(forward.size):
            c, s = math.cos(th[-1]), math.sin(th[-1])
            x.append(x[-1] + c * forward[k] - s * o.mu[k, 1])
            y.append(y[-1] + s * forward[k] + c * o.mu[k, 1])
            th.append(th[-1] + turn[k])
        n = len(x)
        out.append(
            Track(
                t.phase,
                t.enc_t,
                t.enc_r,
                t.enc_l,
                t.t,
                np.array(x) + rng.standard_normal(n) * SIGMA_XY,
                np.array(y) + rng.standard_normal(n) * SIGMA_XY,
                np.array(th) + rng.standard_normal(n) * SIGMA_TH,
                t.phi_r,
                t.phi_l,
            )
        )
    return out


def test_the_banded_normal_equations_are_the_dense_ones(clean: TrackSet) -> None:
    """The band, the coupling to the globals and the globals' own part, entry by entry, against J'WJ
    written out from the Jacobians; and the Jacobians against finite differences of the residuals."""
    track = clean.tracks[0].cut(slice(0, 40))
    d = track_data(track)
    marker = (0.004, -0.003, 0.02)
    noise = Noise(SIGMA_XY, SIGMA_TH, 1e-6, MIN_SLIP)
    o = odometry(d, TRUE)
    poses = np.column_stack([track.x, track.y, track.theta]) + 0.001
    lin = linearise(d, o, poses, marker, noise)
    sy = TrackSystem.build(lin, marker=True)
    H, b = dense_normal(lin, marker=True)
    assert_banded_is_dense(sy, H, b)
    # The Jacobians: a small move of one pose, of a radius, of the marker, against the residuals'.
    h = 1e-7
    for k, col in ((5, 2), (6, 0)):
        moved = poses.copy()
        moved[k, col] += h
        lin2 = linearise(d, o, moved, marker, noise)
        assert np.allclose((lin2.e[k] - lin.e[k]) / h, lin.A[k][:, col], atol=1e-5)
        assert np.allclose((lin2.r[k] - lin.r[k]) / h, lin.C[k][:, col], atol=1e-5)
    o2 = odometry(d, Params(TRUE.r_right + h, TRUE.r_left, TRUE.wheelbase))
    assert np.allclose((o2.mu - o.mu) / h, o.dmu[:, :, 0], atol=1e-4)
    lin3 = linearise(d, o, poses, (marker[0], marker[1] + h, marker[2]), noise)
    assert np.allclose((lin3.r - lin.r) / h, lin.M[:, :, 1], atol=1e-5)


def test_the_search_reweights_the_factors_exactly(clean: TrackSet) -> None:
    """The frozen-geometry likelihood of the noise search is the rebuilt one, at other noise levels."""
    d = track_data(clean.tracks[0])
    o = odometry(d, TRUE)
    poses = start_poses(d, TRUE, (0.0, 0.0, 0.0)) + 0.0005
    lin = linearise(d, o, poses, (0.0, 0.0, 0.0), Noise(SIGMA_XY, SIGMA_TH, 1e-6, MIN_SLIP))
    frozen = FixedGeometry(lin, o)
    for noise in (Noise(0.003, 0.02, 3e-6, MIN_SLIP), Noise(0.001, 0.03, MIN_SLIP, MIN_SLIP)):
        rebuilt = TrackSystem.build(lin.reweighted(o, noise), marker=None).profiled_neg2_log_likelihood()
        assert frozen.neg2_log_likelihood(noise) == pytest.approx(rebuilt, abs=1e-3)


@pytest.mark.parametrize("seed", [0, 1])
def test_data_made_by_the_model_give_back_its_slip_and_the_truth_within_the_bound(
    clean: TrackSet, seed: int
) -> None:
    """1 mm per root metre of slip and the camera's noise are recovered, and the parameters lie within
    3 of their standard deviations, which are the bound of the model at the true noise to 10 %."""
    tracks = _made_by_the_model(clean, 0.001, seed)
    sf = fit(tracks, TRUE, (0.0, 0.0, 0.0), fit_marker=False, sigma=(SIGMA_XY, SIGMA_TH))
    assert 0.0007 < sf.noise.slip_m_per_sqrt_m < 0.0013
    assert sf.noise.sigma_xy == pytest.approx(SIGMA_XY, rel=0.05)
    assert sf.noise.sigma_theta == pytest.approx(SIGMA_TH, rel=0.05)
    std = np.sqrt(np.diag(sf.cov))
    assert np.all(np.abs(sf.params.as_array() - TRUE.as_array()) < 3 * std)
    at_truth = np.sqrt(np.diag(bound(tracks, TRUE, Noise(SIGMA_XY, SIGMA_TH, 1e-6, MIN_SLIP))))
    assert np.allclose(std, at_truth, rtol=0.1)
    assert sf.slip_evidence > 100  # the slip is plain in the likelihood


def test_without_slip_the_model_is_the_white_noise_one(clean: TrackSet) -> None:
    """On a session without slip the slip found is nothing, and the parameters and their standard
    deviations are the white-noise fit's; ml does not refit (its residuals are white)."""
    white = ml.estimate(clean, paper.estimate(clean))
    assert white.diagnostics["model"] == "white camera noise" and not white.diagnostics["slip_like"]
    sigma = (white.diagnostics["sigma_xy"], white.diagnostics["sigma_theta"])
    sf = fit(clean.tracks, white.params, (0.0, 0.0, 0.0), fit_marker=False, sigma=sigma)
    assert sf.noise.slip_m_per_sqrt_m < 1e-5
    assert sf.slip_evidence < 4.0
    std = np.sqrt(np.diag(sf.cov))
    # (white's marker is fitted, the refit's held: compare with the white bound without the marker)
    assert np.all(np.abs(sf.params.as_array() - white.params.as_array()) < 0.5 * std)
    assert np.allclose(std, white.std, rtol=0.1)


def test_pooled_sessions_with_slip_share_the_parameters_and_keep_their_own_slip(tmp_path: Path) -> None:
    """Two sessions whose wheels slip: the pooled ml is their fits combined by inverse covariance (each
    honest on its own), its std about 1/sqrt(2) of one session's, the bound of all the data beside it,
    and each session's slip reported."""
    datas = [
        load(
            simulate_session(
                tmp_path / f"s{k}",
                SimulationConfig(duration=60, validation=0, seed=20 + k, true=TRUE, slip=0.002),
            )
        )
        for k in range(2)
    ]
    singles = [estimate_session(d, ["ml", "paper"], validation=False).estimates["ml"] for d in datas]
    assert all(s.diagnostics["model"] == MODEL for s in singles)
    res = estimate_sessions(datas, ["ml", "paper"])
    pooled = res.estimates["ml"]
    assert pooled.diagnostics["model"] == MODEL and res.noise["model"] == MODEL
    assert set(pooled.diagnostics["slip_m_per_sqrt_m"]) == {d.id for d in datas}
    info = sum(np.linalg.inv(s.cov) for s in singles)
    assert np.allclose(pooled.cov, np.linalg.inv(info), rtol=1e-6)
    assert np.allclose(res.crlb.cov, pooled.cov, rtol=1e-6)
    mean_single = np.mean([s.std for s in singles], axis=0)
    assert np.all(pooled.std < mean_single / math.sqrt(2) * 1.25)
    assert np.all(np.abs(pooled.params.as_array() - TRUE.as_array()) < 4 * pooled.std)
    table = res.to_json()
    assert table["noise"]["model"] == MODEL


def test_a_cross_validation_fold_is_one_step_from_the_fit_to_what_a_new_fit_gives(clean: TrackSet) -> None:
    """ml's refit on three quarters of the samples (a fold of the time-blocked cross-validation) is the
    new fit on them to a small fraction of its standard deviation, for a few factorisations."""
    tracks = _made_by_the_model(clean, 0.001, 3)
    sf = fit(tracks, TRUE, (0.0, 0.0, 0.0), fit_marker=False, sigma=(SIGMA_XY, SIGMA_TH))
    t = np.concatenate([tr.t for tr in tracks])
    keep = t[t < t[0] + 0.75 * (t[-1] - t[0])]
    assert sf.refit is not None
    one_step = sf.refit.on(keep)
    cut = [tr.cut(tr.t <= keep[-1]) for tr in tracks]
    again = fit(cut, sf.params, (0.0, 0.0, 0.0), fit_marker=False, sigma=(SIGMA_XY, SIGMA_TH))
    std = np.sqrt(np.diag(again.cov))
    assert np.all(np.abs(one_step.as_array() - again.params.as_array()) < 0.3 * std)
    assert np.any(np.abs(one_step.as_array() - sf.params.as_array()) > 0.1 * std)  # it did move


def test_the_odometry_weights_stay_finite_when_one_wheel_rests() -> None:
    """A skid-steer turn rolls one wheel and not the other: the forward-turn determinant, written as
    a d - c^2, cancelled to zero there and the whole fit fell back to white noise."""
    from labtool.estimation.slip.factors import Odometry, odometry_weight_entries

    travel = np.array([0.04, 0.0, 0.04, 1e-9])
    odo = Odometry(np.zeros((4, 3)), np.zeros((4, 3, 3)), travel, travel[::-1].copy(), 0.054)
    # (the search for the noise levels tries camera noise down to 0.1 um: the floor is then 1e-22 m^2)
    entries, logdet = odometry_weight_entries(odo, Noise(1e-7, 0.002, 1e-4, MIN_SLIP))
    assert np.all(np.isfinite(entries)) and math.isfinite(logdet)
    assert np.all(entries[[0, 2, 3]] > 0)


def test_the_pooled_covariance_is_widened_by_the_sessions_disagreement_and_never_narrowed() -> None:
    # Three sessions claiming 1e-5 m of std: when they agree to a tenth of that, the pooled std is
    # the inverse-covariance one; when they scatter 4x their claim, it grows by sqrt(chi2 / dof).
    cov = np.diag([1e-10, 1e-10, 4e-10])
    truth = np.array([0.033, 0.033, 0.16])
    rng = np.random.default_rng(7)
    unit = rng.standard_normal((3, 3))

    def pooled(spread: float) -> Estimate:
        each = [
            (f"s{k}", Estimate("ml", Params(*(truth + spread * u * np.sqrt(np.diag(cov)))), cov))
            for k, u in enumerate(unit)
        ]
        return inverse_covariance_mean("ml", each)

    calm, wild = pooled(0.1), pooled(4.0)
    assert calm.diagnostics["consistency"]["scale"] == 1.0
    np.testing.assert_allclose(calm.cov, cov / 3)
    c = wild.diagnostics["consistency"]
    assert c["dof"] == 6 and c["scale"] == pytest.approx(c["chi2"] / 6) and c["scale"] > 4
    np.testing.assert_allclose(wild.cov, cov / 3 * c["scale"])
    mean = truth + 4.0 * unit.mean(axis=0) * np.sqrt(np.diag(cov))  # equal covariances: the plain mean
    np.testing.assert_allclose(wild.params.as_array(), mean)


def test_a_session_without_a_finite_covariance_is_named_not_pooled() -> None:
    from labtool.errors import NotIdentifiable

    good = Estimate("ml", Params(0.033, 0.033, 0.16), np.diag([1e-10, 1e-10, 4e-10]))
    blind = Estimate("ml", Params(0.033, 0.033, 0.16), np.full((3, 3), np.nan))
    with pytest.raises(NotIdentifiable, match="session b: ml has no finite covariance"):
        inverse_covariance_mean("ml", [("a", good), ("b", blind)])
