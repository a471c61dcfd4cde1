"""Robot profiles: the shipped ones, a user's own TOML, real-valued ticks, and files that are not profiles."""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path

import pytest

from labtool.errors import BadInput
from labtool.kinematics.marker import MarkerMount
from labtool.kinematics.profiles import load_profile, profile_toml, shipped_profiles

KHEPERA = (Path(__file__).resolve().parents[1] / "labtool/kinematics/profiles/khepera2.toml").read_text()


def test_the_shipped_profiles_are_the_khepera_the_epuck_and_the_turtlebot():
    assert shipped_profiles() == ["epuck", "khepera2", "turtlebot3_burger"]
    k = load_profile("khepera2")
    assert (k.ticks_per_rev, k.nominal.r_right, k.nominal.wheelbase, k.driver) == (
        600,
        0.008,
        0.053,
        "khepera2",
    )
    e = load_profile("epuck")
    assert (e.ticks_per_rev, e.nominal.r_left, e.nominal.wheelbase, e.has_driver) == (
        1000,
        0.0205,
        0.053,
        False,
    )
    t = load_profile("turtlebot3_burger")
    assert (t.ticks_per_rev, t.nominal.r_right, t.nominal.wheelbase, t.has_driver) == (
        4096,
        0.033,
        0.160,
        False,
    )
    # Speed units in rad/s of the wheel: the Khepera's D unit is 100 pulses/s, the TurtleBot's 0.229 rpm.
    assert k.speed_unit == pytest.approx(100 * 2 * math.pi / 600)
    assert t.speed_unit == pytest.approx(0.229 / 60 * 2 * math.pi, rel=1e-3)


@pytest.mark.parametrize("name", ["epuck", "khepera2", "turtlebot3_burger"])
def test_a_profile_written_out_reads_back_the_same(tmp_path, name):
    profile = dataclasses.replace(
        load_profile(name), marker=MarkerMount(0.05, 0.012, -0.004, math.radians(2.5))
    )
    path = tmp_path / "mine.toml"
    path.write_text(profile_toml(profile))
    again = load_profile(str(path))
    assert dataclasses.replace(again, source="") == dataclasses.replace(profile, source="")
    assert again.source == str(path)


def test_ticks_per_revolution_from_encoder_gear_and_quadrature(tmp_path):
    text = KHEPERA.replace("ticks_per_rev = 600", "encoder_cpr = 64\nquadrature = 4\ngear_ratio = 43.7")
    (tmp_path / "geared.toml").write_text(text)
    assert load_profile(str(tmp_path / "geared.toml")).ticks_per_rev == pytest.approx(64 * 4 * 43.7)
    (tmp_path / "direct.toml").write_text(KHEPERA.replace("ticks_per_rev = 600", "ticks_per_rev = 2796.8"))
    assert load_profile(str(tmp_path / "direct.toml")).ticks_per_rev == 2796.8
    (tmp_path / "bad.toml").write_text(text.replace("quadrature = 4", "quadrature = 3"))
    with pytest.raises(BadInput, match="quadrature must be 1, 2 or 4"):
        load_profile(str(tmp_path / "bad.toml"))


def test_a_profile_marker_is_where_it_was_measured(tmp_path):
    text = KHEPERA.replace("forward = 0.0", "forward = 0.01").replace("yaw_deg = 0.0", "yaw_deg = -3")
    (tmp_path / "m.toml").write_text(text)
    marker = load_profile(str(tmp_path / "m.toml")).marker
    assert marker == MarkerMount(0.04, 0.01, 0.0, math.radians(-3))
    assert marker.axle_offset == (-0.01, 0.0)  # from the LED midpoint back to the axle


def _fifo(tmp_path: Path) -> Path:
    path = tmp_path / "fifo.toml"
    os.mkfifo(path)
    return path


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda d: d / "missing.toml", "does not exist"),
        (lambda d: d, "is a folder"),
        (_fifo, "not a regular file"),
        (lambda d: _write(d / "x.png", b"\x89PNG\r\n\x1a\n\xff\xfe"), "not a text file"),
        (lambda d: _write(d / "x.toml", b"model = "), "not valid TOML"),
        (lambda d: _write(d / "x.toml", KHEPERA.replace("[speed]", "[sped]").encode()), "'speed' is missing"),
        (lambda d: _write(d / "x.toml", KHEPERA.replace("= 600", "= -600").encode()), "must be positive"),
        (lambda d: _write(d / "x.toml", KHEPERA.replace("= 600", '= "600"').encode()), "must be a number"),
        (lambda d: _write(d / "x.toml", KHEPERA.replace("= 600", "= 1e400").encode()), "must be a number"),
        (
            lambda d: _write(
                d / "x.toml", KHEPERA.replace('driver = "khepera2"', 'driver = "roomba"').encode()
            ),
            "unknown",
        ),
        (
            lambda d: _write(d / "x.toml", KHEPERA.replace("separation = 0.040", "separation = 40").encode()),
            "separation",
        ),
        (lambda d: _write(d / "x.toml", b"#" * (2 << 20)), "too large"),
    ],
)
def test_what_is_not_a_profile_gets_one_sentence(tmp_path, make, message):
    path = make(tmp_path)
    with pytest.raises(BadInput, match=message) as info:
        load_profile(str(path))
    assert "\n" not in str(info.value)


def test_an_unknown_name_lists_the_shipped_profiles():
    with pytest.raises(BadInput, match="epuck, khepera2, turtlebot3_burger"):
        load_profile("roomba")


def _write(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path
