"""Recursive least squares: live updates equal the batch recursion, and forgetting keeps it honest."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from labtool.estimation.methods import rls
from labtool.estimation.preparation import prepare_tracks
from labtool.estimation.preparation.wheels import angles_from_counts
from labtool.session.data import EncoderData, SessionData
from labtool.session.reader import load
from labtool.simulation.sessions import SimulationConfig, simulate_session


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> SessionData:
    out = tmp_path_factory.mktemp("rls") / "s"
    return load(simulate_session(out, SimulationConfig(duration=80, validation=0, seed=8)))


def _tracks(data: SessionData):
    return prepare_tracks(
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


def _blinded(data: SessionData, spans: list[tuple[float, float]]) -> SessionData:
    """The session with the camera blind (poses 'missing') over the given spans of time."""
    poses = data.poses
    status = poses.status.copy()
    for a, b in spans:
        status[(poses.t >= a) & (poses.t <= b)] = "missing"
    return replace(data, poses=replace(poses, status=status))


def _live_equals_batch(data: SessionData) -> tuple[rls.RecursiveEstimator, rls.RlsResult]:
    """Fed as a live run delivers the samples, with nothing of the session given but its robot (the
    live one measures the frame period and the instrument lag itself): the batch series, to rounding.

    The first estimates after a short first stretch are ill-conditioned (radii of 2 mm, 1.1 s into a
    session blind at 1.5 s), and the two orders of summation differ there by up to 4e-8; at the end,
    by 1e-12."""
    ts = _tracks(data)
    batch = rls.estimate(ts)
    live = rls.RecursiveEstimator(ticks_per_rev=data.ticks_per_rev, nominal=data.nominal)
    _feed(data, live)
    assert live.lag == ts.instrument_lag
    values = np.array([h.params.as_array() for h in live.history])
    assert values.shape == batch.series.values.shape
    assert np.allclose(values, batch.series.values, rtol=1e-6, atol=0)
    assert np.allclose([h.std for h in live.history], batch.series.std, rtol=1e-6, atol=0)
    assert np.array_equal([h.t for h in live.history], batch.series.t)  # the same increments, each
    assert live.current is not None
    assert np.allclose(live.current.params.as_array(), batch.estimate.params.as_array(), rtol=1e-9, atol=0)
    assert np.allclose(live.current.cov, batch.estimate.cov, rtol=1e-6, atol=0)
    return live, batch


def test_the_live_estimate_measures_the_sampling_as_the_batch_does(session: SessionData) -> None:
    live, _ = _live_equals_batch(session)
    assert live.frame == pytest.approx(0.05, rel=0.02)


def test_camera_gaps_cut_the_live_chain_as_they_cut_the_batch_tracks(session: SessionData) -> None:
    """Where the camera lost the robot (for 1 s, 2.5 s, 0.3 s: six frames, and once in the first
    seconds, inside the warm-up) no increment spans the gap, live or batch: each side is a stretch
    of its own, and the live estimate at the end is the batch rls."""
    gapped = _blinded(session, [(1.5, 1.8), (20.0, 21.0), (45.0, 47.5), (60.0, 60.3)])
    ts = _tracks(gapped)
    assert len(ts.tracks) == 1 and len(ts.increment_tracks) == 5
    live, batch = _live_equals_batch(gapped)
    # Bridging the gaps (the live estimator before: one increment across each) ends elsewhere.
    bridged = rls.RecursiveEstimator(
        ticks_per_rev=gapped.ticks_per_rev, nominal=gapped.nominal, frame=1.0, lag=ts.instrument_lag
    )
    _feed(gapped, bridged)
    assert bridged.current is not None and live.current is not None
    assert not np.allclose(bridged.current.params.as_array(), batch.estimate.params.as_array(), rtol=1e-9)
    assert len(bridged.history) > len(live.history)


def test_a_camera_faster_than_20_hz_is_read_every_third_frame_live_as_in_the_batch(tmp_path) -> None:
    config = SimulationConfig(duration=60, validation=0, seed=3, camera_period=1 / 60)
    fast = _blinded(load(simulate_session(tmp_path / "fast", config)), [(30.0, 31.0)])
    ts = _tracks(fast)
    assert ts.instrument_lag == 5  # counted in increments of three 60 Hz frames, 50 ms
    live, batch = _live_equals_batch(fast)
    assert live.frame == pytest.approx(1 / 60, rel=0.02) and live._stride == 3
    assert batch.estimate.diagnostics["n_updates"] < 0.4 * sum(len(t) - 1 for t in ts.tracks)


@pytest.mark.parametrize("forgetting", [rls.DEFAULT_FORGETTING, 0.5])
def test_the_batch_estimate_summed_in_chunks_is_the_one_pass_estimate_bit_for_bit(
    session: SessionData, forgetting: float
) -> None:
    """Seven rows at a time -- chunks that cut across the tracks' ends and, at forgetting 0.5, across
    the 721-row blocks in which EwSum rescales -- give the numbers of one chunk of every row. The
    residual sums are small differences of the running sums: sums rounded anew at each chunk would
    show here long before they moved an estimate."""
    ts = _tracks(_blinded(session, [(20.0, 21.0), (45.0, 47.5)]))
    assert len(ts.increment_tracks) == 3
    options = rls.RlsOptions(forgetting=forgetting)
    whole = rls.estimate(ts, options, chunk=1 << 30)
    cut = rls.estimate(ts, options, chunk=7)
    assert cut.series.t.size > 1000
    assert np.array_equal(cut.series.t, whole.series.t)
    assert np.array_equal(cut.series.values, whole.series.values)
    assert np.array_equal(cut.series.std, whole.series.std)
    assert np.array_equal(cut.estimate.cov, whole.estimate.cov)
    assert cut.estimate.diagnostics == whole.estimate.diagnostics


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


def test_the_live_warm_up_holds_little_while_the_camera_has_not_seen_the_robot(session: SessionData) -> None:
    """An hour of encoder readings before the first pose (the marker not found yet) is not all held:
    only the newest reading can be needed; then the session is estimated as if fed alone."""
    live = rls.RecursiveEstimator(ticks_per_rev=session.ticks_per_rev, nominal=session.nominal)
    for k in range(60_000):
        live.add_encoder(-3601.0 + 0.06 * k, 0, 0)  # ends 1 s before the session: a gap
    assert live._warm is not None and len(live._warm) == 1
    _feed(session, live)  # the first reading of the session is more than max_gap later: a new stretch
    assert live.current is not None
    batch = rls.estimate(_tracks(session))
    assert np.allclose(live.current.params.as_array(), batch.estimate.params.as_array(), rtol=1e-9, atol=0)
