"""The vectorised kernels the estimators share give what their definitions give, row by row.

Each was rewritten for speed (bench/speed.py: an hour of data in under a second), so each is held
here to a plain loop that says what it computes, on the edge cases the fast form treats apart.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from labtool.estimation.methods.ml.robust import HUBER_SCALE, _huber_cost, _huber_weights
from labtool.estimation.preparation.stretches import printed_step
from labtool.estimation.stats import EwSum, ew_sum, isin_sorted, lagged_instruments, median, wrap_angle
from labtool.estimation.tracks import MIN_TRACK_POSES, Track
from labtool.estimation.trajectory import TrajectoryModel


def _lagged_by_rows(X: np.ndarray, lag: int) -> np.ndarray:
    n = X.shape[0]
    Z = np.full(X.shape, np.nan)
    for i in range(n):
        sides = [X[j] for j in (i - lag, i + lag) if 0 <= j < n]
        if sides:
            Z[i] = sum(sides, 0.0) / len(sides)
    return Z


@pytest.mark.parametrize("lag", [1, 2, 3, 5])
@pytest.mark.parametrize("n", [0, 1, 2, 3, 4, 5, 6, 7, 9, 10, 11, 40])
def test_lagged_instruments_are_the_mean_of_the_rows_lag_before_and_after(n, lag):
    X = np.random.default_rng(n * 10 + lag).normal(size=(n, 2))
    got = lagged_instruments(X, lag)
    assert got.shape == X.shape
    assert np.array_equal(got, _lagged_by_rows(X, lag), equal_nan=True)


def test_lagged_instruments_of_lag_zero_are_the_rows_themselves():
    X = np.arange(6).reshape(3, 2)
    assert np.array_equal(lagged_instruments(X, 0), X.astype(float))


def _ew_by_rows(x: np.ndarray, lam: float) -> np.ndarray:
    out = np.empty_like(x, dtype=float)
    s = np.zeros(x.shape[1:])
    for k in range(x.shape[0]):
        s = lam * s + x[k]
        out[k] = s
    return out


@pytest.mark.parametrize("lam", [0.5, 0.99, 0.9995, 1.0])
@pytest.mark.parametrize("shape", [(0,), (1,), (7,), (3000, 1), (2500, 3), (400, 2, 2)])
def test_ew_sum_is_the_exponentially_weighted_running_sum(shape, lam):
    x = np.random.default_rng(len(shape)).normal(size=shape)
    got = ew_sum(x, lam)
    assert got.shape == x.shape
    np.testing.assert_allclose(got, _ew_by_rows(x, lam), rtol=1e-9, atol=1e-9)


def test_ew_sum_reads_a_column_major_table_as_a_row_major_one():
    x = np.random.default_rng(3).normal(size=(5000, 6))
    assert np.array_equal(ew_sum(np.asfortranarray(x), 0.9995), ew_sum(x, 0.9995))


@pytest.mark.parametrize("lam", [0.5, 0.9995, 1.0])
def test_ew_sum_in_chunks_is_ew_sum_of_all_rows_bit_for_bit(lam):
    """Cut anywhere -- an empty chunk, one row, at and across the ends of the 721-row blocks of lam 0.5
    -- the chunks' sums are those of one pass (rls takes small differences of them)."""
    x = np.random.default_rng(5).normal(size=(3000, 3))
    cuts = [0, 1, 1, 2, 700, 721, 1500, 2999, 3000]
    sums = EwSum(lam)
    got = np.concatenate([sums(x[a:b]) for a, b in itertools.pairwise(cuts)])
    assert np.array_equal(got, ew_sum(x, lam))


def test_huber_cost_and_weights_on_both_sides_of_the_threshold():
    at = HUBER_SCALE
    r = np.array([0.0, -1.5, at, -at, np.nextafter(at, 0.0), np.nextafter(at, 9.0), -7.0, 40.0])
    a = np.abs(r)
    cost = np.where(a > at, at * (2.0 * a - at), a * a)
    assert _huber_cost(r) == float(np.sum(cost))
    assert np.array_equal(_huber_weights(r), np.where(a > at, at / np.maximum(a, at), 1.0))
    assert _huber_cost(np.array([1.0, np.inf])) == np.inf


def test_wrap_angle_is_the_remainder_for_every_angle():
    rng = np.random.default_rng(4)
    special = [math.pi, -math.pi, 3 * math.pi, -3 * math.pi, 2 * math.pi, -2 * math.pi, 0.0, -0.0]
    special += [np.nextafter(math.pi, 0.0), np.nextafter(-math.pi, 0.0), 1e300, -1e300, np.nan]
    for scale in (0.01, 1.0, 4.0, 1e6):
        a = np.concatenate([special, rng.normal(size=5000) * scale])
        expected = (a + math.pi) % (2.0 * math.pi) - math.pi
        assert np.array_equal(wrap_angle(a), expected, equal_nan=True)
    assert wrap_angle(7.0) == (7.0 + math.pi) % (2.0 * math.pi) - math.pi


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 10, 11, 1001])
def test_median_is_numpys_to_the_bit(n):
    rng = np.random.default_rng(n)
    signed_zeros = np.where(rng.normal(size=n) > 0, -0.0, 1.0)
    for x in (rng.normal(size=n), np.round(rng.normal(size=n), 1), signed_zeros):
        got, expected = median(x), np.median(x)
        assert got == expected and np.signbit(got) == np.signbit(expected)
    if n > 2:
        x = rng.normal(size=n)
        x[n // 2] = np.nan
        assert np.isnan(median(x))
    windows = rng.normal(size=(50, n, 2))
    assert np.array_equal(median(windows, axis=1), np.median(windows, axis=1))


def test_member_is_isin_for_sorted_times():
    rng = np.random.default_rng(6)
    t = np.sort(rng.uniform(0, 100, 3000))
    known = np.sort(np.concatenate([rng.choice(t, 1000, replace=False), rng.uniform(0, 100, 50)]))
    assert np.array_equal(isin_sorted(t, known), np.isin(t, known))
    assert not isin_sorted(t, np.empty(0)).any()


def test_between_is_the_samples_inside_and_within_the_encoder_readings():
    rng = np.random.default_rng(7)
    for _ in range(500):
        enc_t = np.sort(np.round(rng.uniform(0, 10, rng.integers(1, 40)), 1))  # ties among the readings
        t = np.unique(np.round(rng.uniform(-1, 11, rng.integers(1, 60)), 1))
        track = Track("p", enc_t, enc_t * 2, enc_t * 3, t, t + 1, t + 2, t + 3, t + 4, t + 5)
        t0, t1 = np.sort(np.round(rng.uniform(-1, 11, 2), 1))
        enc = (enc_t >= t0) & (enc_t <= t1)
        cam = (t >= t0) & (t <= t1)
        if enc.sum() >= 2:
            cam &= (t >= enc_t[enc][0]) & (t <= enc_t[enc][-1])
        part = track.between(t0, t1)
        if enc.sum() < 2 or cam.sum() < MIN_TRACK_POSES:
            assert part is None
            continue
        assert part is not None
        assert np.array_equal(part.enc_t, enc_t[enc]) and np.array_equal(part.enc_l, enc_t[enc] * 3)
        assert np.array_equal(part.t, t[cam]) and np.array_equal(part.phi_l, t[cam] + 5)


def test_split_gives_the_positions_and_headings_of_the_stacked_residuals():
    tracks = []
    for n in (4, 7, 5):
        t = np.arange(n, dtype=float)
        tracks.append(Track("p", t, t, t, t, t, t, t, t, t))
    model = TrajectoryModel(tracks)
    heading = np.concatenate([np.repeat([False, False, True], len(t)) for t in tracks])
    r = np.random.default_rng(8).normal(size=heading.size)
    positions, headings = model.split(r)
    assert np.array_equal(positions, r[~heading]) and np.array_equal(headings, r[heading])
    one = TrajectoryModel(tracks[:1])
    assert np.shares_memory(one.split(r[:12])[1], r)  # one track: views, no copy


def test_printed_step_is_the_last_digit_every_time_needs():
    t = np.round(np.arange(5000) * 0.05, 2)
    assert printed_step(t) == 0.01
    late = t.copy()
    late[4000] += 0.0001  # printed to four decimals far past the first thousand times
    assert printed_step(late) == 1e-4
    assert printed_step(np.random.default_rng(9).uniform(0, 100, 3000)) == 0.0  # full floats
