"""Recursive least squares: live updates equal the batch recursion, and forgetting keeps it honest."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from labtool.estimation.methods import rls
from labtool.estimation.tracks import angles_from_counts, build_tracks
from labtool.session.data import EncoderData, SessionData
from labtool.session.reader import load
from labtool.simulation.sessions import SimulationConfig, simulate_session


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> SessionData:
    out = tmp_path_factory.mktemp("rls") / "s"
    return load(simulate_session(out, SimulationConfig(duration=80, validation=0, seed=8)))


def _tracks(data: SessionData):
    return build_tracks(
        data, [data.phase("identification")], angles_from_counts(data.encoders, data.ticks_per_rev)
    )


def _feed(data: SessionData, est: rls.RecursiveEstimator) -> None:
    """Samples in the order a live run delivers them."""
    enc, poses = data.encoders, data.poses
    events = sorted(
        [(t, 1, i) for i, t in enumerate(enc.t)] + [(t, 0, i) for i, t in enumerate(poses.t)],
        key=lambda e: e[:2],
    )
    for _, kind, i in events:
        if kind == 1:
            est.add_encoder(float(enc.t[i]), int(enc.left[i]), int(enc.right[i]))
        else:
            ok = poses.status[i] == "ok"
            est.add_pose(float(poses.t[i]), poses.x[i], poses.y[i], poses.theta[i], ok)
    est.flush()  # the run ends: the last increments have no 'after' instrument


def test_live_estimator_reproduces_the_batch_series(session: SessionData) -> None:
    ts = _tracks(session)
    batch = rls.estimate(ts)
    live = rls.RecursiveEstimator(
        ticks_per_rev=session.ticks_per_rev, nominal=session.nominal, lag=ts.instrument_lag
    )
    _feed(session, live)
    values = np.array([h.params.as_array() for h in live.history])
    std = np.array([h.std for h in live.history])
    assert values.shape == batch.series.values.shape
    assert np.allclose(values, batch.series.values, rtol=1e-9, atol=0)
    assert np.allclose(std, batch.series.std, rtol=1e-6, atol=0)
    assert np.allclose([h.t for h in live.history], batch.series.t)


def test_rls_ends_near_the_truth_with_an_honest_interval(tmp_path) -> None:
    """Over 24 sessions its 95 % intervals hold the truth about 95 % of the time, and its errors are
    the size its standard deviations say (neither overstated nor understated by half).

    Here coverage 92-96 % and z RMS 0.90-1.15; an interval half or twice its width would put the RMS
    near 2 or 0.5. The 100-session figures are bench/accuracy.py's (docs/benchmarks.md)."""
    z = []
    for seed in range(24):
        config = SimulationConfig(duration=40, validation=0, seed=seed)
        data = load(simulate_session(tmp_path / f"s{seed}", config))
        est = rls.estimate(_tracks(data)).estimate
        z.append((est.params.as_array() - data.truth.as_array()) / est.std)
    z = np.array(z)
    coverage = np.mean(np.abs(z) < 1.96, axis=0)
    assert np.all((coverage >= 0.85) & (coverage <= 1.0)), coverage
    rms = np.sqrt(np.mean(z**2, axis=0))
    assert np.all((rms > 0.7) & (rms < 1.4)), rms


def test_forgetting_keeps_the_covariance_from_collapsing(session: SessionData) -> None:
    ts = _tracks(session)
    short = rls.estimate(ts, rls.RlsOptions(forgetting=0.99)).series  # memory 100 increments (5 s)
    plain = rls.estimate(ts, rls.RlsOptions(forgetting=1.0)).series
    n = short.t.size
    # Without forgetting the error bars keep shrinking; with it they level off at the memory's worth.
    assert plain.std[-1, 0] < 0.6 * plain.std[n // 4, 0]
    assert short.std[-1, 0] > 0.5 * short.std[n // 4, 0]
    assert short.std[-1, 0] > 2 * plain.std[-1, 0]


def test_an_encoder_gap_splits_live_and_batch_alike(session: SessionData) -> None:
    enc = session.encoders
    keep = (enc.t < 30.0) | (enc.t > 31.0)  # the robot link dropped for a second
    gapped = replace(session, encoders=EncoderData(enc.t[keep], enc.left[keep], enc.right[keep]))
    ts = _tracks(gapped)
    assert len(ts.tracks) == 2
    batch = rls.estimate(ts)
    live = rls.RecursiveEstimator(
        ticks_per_rev=gapped.ticks_per_rev, nominal=gapped.nominal, lag=ts.instrument_lag
    )
    _feed(gapped, live)
    assert np.allclose([h.params.as_array() for h in live.history], batch.series.values, rtol=1e-9, atol=0)
