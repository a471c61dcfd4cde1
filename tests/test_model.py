import math

import numpy as np
import pytest

from labtool.errors import BadInput
from labtool.kinematics.params import Params
from labtool.kinematics.profiles import load_profile


def test_alphas_and_back():
    p = Params(0.00795, 0.00803, 0.0542)
    assert p.alpha_right == pytest.approx(0.00795 / 0.0542)
    assert p.alpha_left == pytest.approx(-0.00803 / 0.0542)
    back = Params.from_alphas(p.alpha_right, p.alpha_left, p.r_left)
    assert np.allclose(back.as_array(), p.as_array(), rtol=1e-12)


def test_c_matrix_is_physical_and_rows_give_back_the_parameters():
    p = Params(0.00798, 0.00799, 0.05507)
    c = p.c_matrix()
    # The physical model forces c11*c22 + c12*c21 = 0.
    assert c[0, 0] * c[1, 1] + c[0, 1] * c[1, 0] == pytest.approx(0.0, abs=1e-15)
    row1, row2 = Params.from_c_rows(c)
    assert np.allclose(row1.as_array(), p.as_array(), rtol=1e-12)
    assert np.allclose(row2.as_array(), p.as_array(), rtol=1e-12)


def test_paper_table1_nominal_values():
    """Table 1 of the paper: nominal c11 = c12 = 0.4 cm/rad and |alpha| = 0.15 for the Khepera II."""
    profile = load_profile("khepera2")
    c = profile.nominal.c_matrix()
    assert c[0, 0] == pytest.approx(0.004)
    assert c[0, 1] == pytest.approx(0.004)
    assert abs(c[1, 0]) == pytest.approx(0.15, rel=0.01)
    assert profile.ticks_per_rev == 600
    # 1 speed unit = 1 pulse / 10 ms.
    assert profile.speed_unit == pytest.approx(100 * 2 * math.pi / 600)


def test_parse_params_from_the_command_line():
    assert Params.parse("0.008,0.0081, 0.053") == Params(0.008, 0.0081, 0.053)
    for bad in ("1,2", "a,b,c", "0.008,-0.008,0.053", "nan,1,1"):
        with pytest.raises(BadInput, match="R_RIGHT,R_LEFT,WHEELBASE"):
            Params.parse(bad)


def test_unknown_profile_says_what_to_give(tmp_path):
    with pytest.raises(BadInput, match="khepera2"):
        load_profile("no-such-robot")
    broken = tmp_path / "robot.toml"
    broken.write_text('model = "x"\n')
    with pytest.raises(BadInput, match="not a valid robot profile"):
        load_profile(str(broken))
