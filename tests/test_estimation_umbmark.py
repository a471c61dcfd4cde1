"""UMBmark (Borenstein & Feng 1996) on closed squares driven both ways."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from estimation_cases import TRUE

from labtool.estimation import estimate_session
from labtool.session.reader import load
from labtool.simulation.core import LabConfig
from labtool.simulation.segments import umbmark_session


@pytest.fixture(scope="module")
def squares(tmp_path_factory: pytest.TempPathFactory):
    folder = umbmark_session(tmp_path_factory.mktemp("umb") / "sq", LabConfig(seed=9), runs=2)
    return estimate_session(load(folder))


def test_umbmark_finds_the_diameter_ratio_and_the_heading_scale(squares) -> None:
    est = squares.estimates["umbmark"]
    nominal = squares.nominal
    e_d = (TRUE.r_right / TRUE.r_left) / (nominal.r_right / nominal.r_left)
    assert est.extra["E_d"] == pytest.approx(e_d, abs=1.5e-3)
    # Squares carry no scale: the mean radius stays nominal, and the wheelbase absorbs the scale so that
    # the heading (mean radius / wheelbase) comes out right.
    p = est.params
    assert 0.5 * (p.r_right + p.r_left) == pytest.approx(0.5 * (nominal.r_right + nominal.r_left), rel=1e-3)
    true_heading = (TRUE.r_right + TRUE.r_left) / TRUE.wheelbase
    assert (p.r_right + p.r_left) / p.wheelbase == pytest.approx(true_heading, rel=5e-3)
    assert "nominal" in est.diagnostics["note"]


def test_square_sessions_also_run_the_trajectory_methods(squares) -> None:
    """The camera saw the squares, so paper and ml run too, and ml does better than UMBmark."""
    assert squares.ok and squares.default == "ml"
    ml, umb = squares.estimates["ml"].params, squares.estimates["umbmark"].params
    ml_err = max(abs(a / b - 1) for a, b in zip(ml.as_array(), TRUE.as_array(), strict=True))
    umb_err = max(abs(a / b - 1) for a, b in zip(umb.as_array(), TRUE.as_array(), strict=True))
    assert ml_err < umb_err
    assert math.isfinite(squares.estimates["umbmark"].std[2])


def test_umbmark_needs_both_directions(tmp_path: Path) -> None:
    from labtool.errors import NotIdentifiable
    from labtool.estimation.methods import umbmark
    from labtool.estimation.preparation.wheels import angles_from_counts

    data = load(umbmark_session(tmp_path / "one", LabConfig(seed=1), runs=1))
    only_cw = type(data)(**{**data.__dict__, "phases": tuple(p for p in data.phases if "ccw" not in p.name)})
    with pytest.raises(NotIdentifiable, match="both clockwise and counter-clockwise"):
        umbmark.estimate(only_cw, angles_from_counts(data.encoders, data.ticks_per_rev))


def test_the_exact_correction_is_shown_and_borensteins_first_order_one_kept(tmp_path: Path) -> None:
    """0.4 m squares, 0.5 % diameter ratio, wheelbase right: the first-order formulas are visibly off."""
    from labtool.estimation.methods import umbmark
    from labtool.estimation.preparation.wheels import angles_from_counts
    from labtool.kinematics.params import Params

    true = Params(0.00802, 0.00798, 0.053)
    cfg = LabConfig(true=true, seed=3, sigma_xy=0.0, sigma_theta=0.0)
    data = load(umbmark_session(tmp_path / "sq", cfg, runs=1, side=0.4))
    est = umbmark.estimate(data, angles_from_counts(data.encoders, data.ticks_per_rev))
    e_d = (true.r_right / true.r_left) / (data.nominal.r_right / data.nominal.r_left)
    first = est.extra["first_order"]
    assert est.diagnostics["correction"] == "exact (iterated)"
    assert est.extra["E_d"] == pytest.approx(e_d, abs=2e-5)
    assert est.extra["E_b"] == pytest.approx(1.0, abs=1e-4)
    assert abs(first["E_d"] - e_d) > 5e-4 and abs(first["E_b"] - 1.0) > 1e-3
    assert est.params.wheelbase == pytest.approx(true.wheelbase, rel=1e-4)
    assert first["wheelbase"] == pytest.approx(data.nominal.wheelbase * first["E_b"])


def test_the_printed_table_says_which_correction_umbmark_shows(squares) -> None:
    from labtool.export.tables import render_text

    obj = squares.to_json()
    umb = obj["methods"]["umbmark"]
    text = render_text(obj)
    line = next(ln for ln in text.splitlines() if ln.startswith("umbmark shows the"))
    assert f"exact (iterated) correction: E_d {umb['E_d']:.5f}, E_b {umb['E_b']:.5f}" in line
    first = umb["first_order"]
    assert f"Borenstein's first order: E_d {first['E_d']:.5f}, E_b {first['E_b']:.5f}" in line
