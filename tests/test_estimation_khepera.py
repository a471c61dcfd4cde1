"""Table 1 of the paper as a case: a simulated Khepera II with the parameters its estimates imply.

Antonelli & Chiaverini's proposed estimates (c11 = 0.3990 cm, c12 = 0.3995 cm,
alpha_R = 0.1449) imply r_right = 7.98 mm, r_left = 7.99 mm, wheelbase =
55.07 mm. A simulated robot with those values is recovered, and the
4-parameter fit's consistency residual c11 c22 + c12 c21 is zero within its
uncertainty -- until the model is violated (a marker 5 mm to the side of the
wheel axle), when it is many standard deviations off and a warning says so.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from estimation_cases import KHEPERA_TABLE1

from labtool.estimation import estimate_session
from labtool.kinematics.marker import MarkerMount
from labtool.kinematics.profiles import load_profile
from labtool.planning.paths import make_path
from labtool.session.reader import load
from labtool.simulation.core import LabConfig, Segment, simulate_segments


def _khepera(tmp_path: Path, name: str, **config: object) -> Path:
    profile = load_profile("khepera2")
    ident = make_path("generic", 100, profile, seed=7)
    val = make_path("figure8", 40, profile)
    segs = [Segment("identification", ident.duration, ident), Segment("validation", val.duration, val)]
    return simulate_segments(tmp_path / name, segs, LabConfig(true=KHEPERA_TABLE1, seed=7, **config))


@pytest.fixture(scope="module")
def table1(tmp_path_factory: pytest.TempPathFactory):
    return estimate_session(load(_khepera(tmp_path_factory.mktemp("k"), "table1")))


def test_table1_khepera_is_recovered(table1) -> None:
    assert table1.ok
    truth = KHEPERA_TABLE1.as_array()
    for name in ("ml", "paper"):
        est = table1.estimates[name]
        assert np.all(np.abs(est.params.as_array() - truth) < 4 * est.std), name
    ml = table1.estimates["ml"]
    assert np.all(np.abs(ml.params.as_array() / truth - 1) < 1e-3)
    # The paper's own numbers, in its units (cm/rad): c11 = rR/2, c12 = rL/2, alpha_R = rR/b.
    assert ml.params.r_right / 2 * 100 == pytest.approx(0.3990, abs=0.0005)
    assert ml.params.r_left / 2 * 100 == pytest.approx(0.3995, abs=0.0005)
    assert ml.params.alpha_right == pytest.approx(0.1449, abs=0.0005)


def test_calibration_beats_nominal_on_validation(table1) -> None:
    val = table1.validation
    assert val["ml"].summary()["pos_max"] * 5 < val["nominal"].summary()["pos_max"]


def test_four_param_consistency_is_zero_when_the_model_holds(table1) -> None:
    four = table1.four
    assert abs(four.consistency) < 4 * four.consistency_std
    assert not any("violates the physical model" in w for w in table1.warnings)


def test_four_param_consistency_flags_a_marker_off_the_axle(tmp_path: Path) -> None:
    res = estimate_session(load(_khepera(tmp_path, "offset", marker=MarkerMount(left=0.005))))
    four = res.four
    assert abs(four.consistency) > 6 * four.consistency_std
    # c11 c22 + c12 c21 = 2 d rR rL / b^2 for a lateral offset d: positive, and of that size.
    expected = 2 * 0.005 * KHEPERA_TABLE1.r_right * KHEPERA_TABLE1.r_left / KHEPERA_TABLE1.wheelbase**2
    assert four.consistency == pytest.approx(expected, rel=0.3)
    assert any("violates the physical model" in w for w in res.warnings)
