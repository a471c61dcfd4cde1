"""A small, fast Monte Carlo: the reported uncertainty of ml and paper matches their actual scatter.

16 simulated sessions of 40 s, truth 1-3 % off nominal. The full 100-run
version with the accuracy targets is bench/accuracy.py; here the bounds are
loose but would fail if an interval were half or twice its proper width.
"""

from __future__ import annotations

import numpy as np
import pytest

from labtool.estimation.crlb import cramer_rao
from labtool.estimation.methods import ml, paper
from labtool.estimation.preparation import prepare_tracks
from labtool.estimation.preparation.wheels import angles_from_counts
from labtool.kinematics.params import Params
from labtool.session.reader import load
from labtool.simulation.sessions import SimulationConfig, simulate_session

RUNS = 16


@pytest.fixture(scope="module")
def monte_carlo(tmp_path_factory: pytest.TempPathFactory) -> dict[str, np.ndarray]:
    root = tmp_path_factory.mktemp("mc")
    rng = np.random.default_rng(2024)
    out: dict[str, list[np.ndarray]] = {"paper": [], "paper_std": [], "ml": [], "ml_std": [], "crlb": []}
    for i in range(RUNS):
        off = rng.choice([-1, 1], 3) * rng.uniform(0.01, 0.03, 3)
        true = Params.from_array(np.array([0.008, 0.008, 0.053]) * (1 + off))
        cfg = SimulationConfig(duration=40, validation=0, seed=100 + i, true=true)
        data = load(simulate_session(root / f"s{i}", cfg))
        ts = prepare_tracks(
            data, [data.phase("identification")], angles_from_counts(data.encoders, data.ticks_per_rev)
        )
        p = paper.estimate(ts)
        m = ml.estimate(ts, p)
        truth = true.as_array()
        out["paper"].append(p.params.as_array() / truth - 1)
        out["paper_std"].append(p.std / truth)
        out["ml"].append(m.params.as_array() / truth - 1)
        out["ml_std"].append(m.std / truth)
        out["crlb"].append(cramer_rao(ts.tracks, true, cfg.sigma_xy, cfg.sigma_theta).std / truth)
    return {k: np.array(v) for k, v in out.items()}


@pytest.mark.parametrize("method", ["ml", "paper"])
def test_intervals_cover_the_truth(monte_carlo: dict[str, np.ndarray], method: str) -> None:
    err, std = monte_carlo[method], monte_carlo[f"{method}_std"]
    covered = np.abs(err) <= 1.96 * std
    assert covered.mean() >= 0.8  # 95 % expected; 48 intervals
    z = err / std
    assert 0.6 < np.sqrt(np.mean(z**2)) < 1.5  # reported std within a factor 1.5 of the scatter


def test_ml_is_near_the_cramer_rao_bound_and_paper_is_not(monte_carlo: dict[str, np.ndarray]) -> None:
    crlb = np.sqrt(np.mean(monte_carlo["crlb"] ** 2, axis=0))
    ml_rmse = np.sqrt(np.mean(monte_carlo["ml"] ** 2, axis=0))
    paper_rmse = np.sqrt(np.mean(monte_carlo["paper"] ** 2, axis=0))
    assert np.all(ml_rmse < 1.6 * crlb)
    assert np.all(paper_rmse > 3 * crlb)
