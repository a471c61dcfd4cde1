"""Validation: dead reckoning on data the estimate never saw, against the camera."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from estimation_cases import TRUE

from labtool.errors import SessionError
from labtool.estimation import estimate_session
from labtool.estimation.validation import validate
from labtool.kinematics.params import Params
from labtool.session.reader import load
from labtool.simulation.sessions import SimulationConfig, simulate_session


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory):
    # Truth 2 % off nominal, as the accuracy target states.
    true = Params(0.008 * 1.02, 0.008 * 0.98, 0.053 * 1.02)
    cfg = SimulationConfig(duration=60, validation=40, seed=12, true=true)
    return load(simulate_session(tmp_path_factory.mktemp("val") / "s", cfg)), true


def test_true_parameters_leave_only_camera_noise(session) -> None:
    data, true = session
    res = validate(data, {"true": true})
    s = res["true"].summary()
    assert s["pos_rms"] < 0.004  # 2 mm camera noise per axis: ~2.8 mm RMS norm
    assert s["heading_rms"] < 0.035  # 1.5 degree heading noise
    assert s["distance"] > 2.0
    assert res["nominal"].summary()["pos_max"] > 10 * s["pos_max"]


def test_a_c_matrix_validates_like_its_parameters(session) -> None:
    data, true = session
    res = validate(data, {"params": true, "c": true.c_matrix()})
    a, b = res["params"].summary(), res["c"].summary()
    assert a["pos_rms"] == pytest.approx(b["pos_rms"], rel=1e-9)


def test_calibrated_parameters_cut_the_validation_error_tenfold(session) -> None:
    data, _ = session
    res = estimate_session(data)
    nominal = res.validation["nominal"].summary()["pos_max"]
    assert res.validation["ml"].summary()["pos_max"] * 10 < nominal
    assert res.cross_validation is None  # there is a validation phase


def test_without_a_validation_phase_time_blocks_are_cross_validated(tmp_path: Path) -> None:
    data = load(simulate_session(tmp_path / "cv", SimulationConfig(duration=60, validation=0, seed=3)))
    res = estimate_session(data)
    assert res.validation is None
    cv = res.to_json()["cross_validation"]
    assert cv["kind"] == "time-blocked cross-validation" and cv["blocks"] == 4
    assert "no validation phase" in cv["note"]
    assert cv["ml"]["pos_rms"] < cv["nominal"]["pos_rms"]
    with pytest.raises(SessionError, match="no 'validation' phase"):
        validate(data, {"true": TRUE})


def test_errors_grow_from_the_aligned_start(session) -> None:
    data, true = session
    bad = Params(true.r_right * 1.01, true.r_left, true.wheelbase)
    r = validate(data, {"bad": bad})["bad"]
    early = r.pos_err[r.t < r.t[0] + 2.0].mean()
    assert early < 0.01 and r.pos_err.max() > 3 * early
    assert np.all(np.isfinite(r.heading_err))
