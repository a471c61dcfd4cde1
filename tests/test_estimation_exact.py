"""Exactness: on noise-free data every method but four_param recovers the truth within 0.02 %.

What is left at that level is the 60 ms encoder sampling and the 600-tick
quantisation, not the methods; four_param is excluded because it has a
fourth free parameter to absorb them with, and umbmark because it keeps the
mean radius at its nominal value by design (see test_estimation_umbmark).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from estimation_cases import TRUE, noise_free

from labtool.estimation import estimate_session
from labtool.estimation.methods import endpoints, paper, rls, velocity
from labtool.estimation.preparation import prepare_tracks
from labtool.estimation.preparation.wheels import angles_from_counts, angles_from_speeds
from labtool.kinematics.profiles import load_profile
from labtool.planning.paths import make_path
from labtool.session.reader import load
from labtool.simulation.core import LabConfig, Segment, simulate_segments
from labtool.simulation.segments import endpoint_session
from labtool.simulation.sessions import SimulationConfig, simulate_session

LIMIT = 2e-4  # 0.02 %


def rel_error(params, truth=TRUE) -> np.ndarray:
    return np.abs(params.as_array() / truth.as_array() - 1.0)


@pytest.fixture(scope="module")
def clean(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("exact") / "clean"
    return simulate_session(
        out, SimulationConfig(duration=100, validation=20, seed=11, sigma_xy=0.0, sigma_theta=0.0)
    )


@pytest.fixture(scope="module")
def results(clean: Path):
    return estimate_session(load(clean))


@pytest.mark.parametrize("method", ["ml", "paper", "rls"])
def test_trajectory_methods_are_exact_on_noise_free_data(results, method: str) -> None:
    assert results.ok
    err = rel_error(results.estimates[method].params)
    assert err.max() < LIMIT, f"{method}: {err * 100} %"


def test_four_param_model_is_consistent_on_noise_free_data(results) -> None:
    four = results.four
    assert four is not None
    # Row 2 is step 1 itself; row 1 carries the extra freedom, still within 0.2 %.
    row1, row2 = four.implied()
    assert rel_error(row2).max() < 5 * LIMIT
    assert rel_error(row1).max() < 2e-3
    assert abs(four.consistency_relative) < 5e-3


def test_paper_without_instruments_is_biased_by_encoder_quantisation(clean: Path) -> None:
    """Why paper uses instrumental variables: plain least squares on successive increments is
    pulled toward zero by the quantisation error of the wheel-angle increments."""
    data = load(clean)
    ts = prepare_tracks(
        data, [data.phase("identification")], angles_from_counts(data.encoders, data.ticks_per_rev)
    )
    plain = paper.estimate(ts, instruments=False)
    iv = paper.estimate(ts)
    assert rel_error(iv.params).max() < LIMIT
    assert rel_error(plain.params).max() > rel_error(iv.params).max()


def test_endpoints_method_is_exact_on_noise_free_endpoint_data(tmp_path: Path) -> None:
    folder = endpoint_session(tmp_path / "ends", LabConfig(seed=4, **noise_free()), motions=12)
    data = load(folder)
    est = endpoints.estimate(
        data, angles_from_counts(data.encoders, data.ticks_per_rev), list(data.phases_named("trajectory"))
    )
    assert rel_error(est.params).max() < LIMIT
    # and the session entry point picks it as the method of an endpoint session
    res = estimate_session(data)
    assert res.ok and res.default == "endpoints"
    assert list(res.estimates) == ["endpoints"]


def test_velocity_method_is_exact_on_noise_free_speed_data(tmp_path: Path) -> None:
    profile = load_profile("khepera2")
    sched = make_path("generic", 80, profile, seed=2)
    cfg = LabConfig(seed=2, wheel_speeds=True, zero_counts=True, **noise_free())
    folder = simulate_segments(tmp_path / "speeds", [Segment("identification", sched.duration, sched)], cfg)
    data = load(folder)
    ts = prepare_tracks(
        data, [data.phase("identification")], angles_from_speeds(data.encoders, data.ticks_per_rev)
    )
    assert rel_error(velocity.estimate(ts).params).max() < LIMIT
    # counts that never move: only velocity can run, and it is the default
    res = estimate_session(data)
    assert res.ok and res.default == "velocity" and list(res.estimates) == ["velocity"]


def test_rls_series_learns_and_ends_at_its_estimate(results) -> None:
    series = results.rls.series
    assert series.t.size > 500
    assert np.all(np.diff(series.t) > 0)
    final = series.values[-1]
    assert np.allclose(final, results.estimates["rls"].params.as_array())
    # the early estimates are further from the truth than the last one (it learns)
    first = np.abs(series.values[0] / TRUE.as_array() - 1).max()
    assert first > np.abs(final / TRUE.as_array() - 1).max()


def test_rls_without_forgetting_converges_to_the_batch_least_squares_of_all_data(tmp_path: Path) -> None:
    """With no forgetting, the recursion's last step-1 estimate is the batch instrumental-variable fit
    of every increment (paper's step 1), and its parameters agree with paper's batch estimate."""
    folder = simulate_session(tmp_path / "noisy", SimulationConfig(duration=100, validation=0, seed=11))
    data = load(folder)
    ts = prepare_tracks(
        data, [data.phase("identification")], angles_from_counts(data.encoders, data.ticks_per_rev)
    )
    recursive = rls.estimate(ts, rls.RlsOptions(forgetting=1.0)).estimate
    batch_alpha = paper.step1(ts.tracks, ts.instrument_lag).coef
    alpha = np.array([recursive.params.alpha_right, recursive.params.alpha_left])
    np.testing.assert_allclose(alpha, batch_alpha, rtol=1e-6)
    batch = paper.estimate(ts)
    assert np.all(np.abs(recursive.params.as_array() - batch.params.as_array()) < 2.5 * batch.std)
