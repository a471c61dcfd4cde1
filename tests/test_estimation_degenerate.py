"""No input makes a fit method raise (issue 21): degenerate data are exit 5 with the reason, through
`labtool estimate` on a session folder, for the full estimate and for every method alone.

A real recording ended in `numpy.linalg.LinAlgError: Singular matrix` in paper's step 1 and in ml;
a frozen pose stream in a ZeroDivisionError. Each case below is a simulated session edited the way
a recorder or a robot makes it degenerate, read by the same reader as any folder.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import pytest
from estimation_cases import hold, single_phase

from labtool.cli import main
from labtool.estimation import estimate_session
from labtool.estimation.pipeline import METHODS
from labtool.kinematics.profiles import load_profile
from labtool.planning.paths import make_path
from labtool.session.reader import load
from labtool.simulation.segments import spin, straight
from labtool.simulation.spoil import rewrite_csv

Rows = list[list[str]]
MIXED = [(0, 8, 12), (6, 12, 8), (12, -6, 6), (16, 10, 10), (20, 12, 6)]  # arcs both ways, a spin, a line


def _edit(name: str, fn: Callable[[list[str], Rows], None]) -> Callable[[Path], None]:
    def edit(folder: Path) -> None:
        def apply(h: list[str], rows: Rows) -> tuple[list[str], Rows]:
            fn(h, rows)
            return h, rows

        rewrite_csv(folder, name, apply)

    return edit


def _same(*columns: str) -> Callable[[list[str], Rows], None]:
    def fn(h: list[str], rows: Rows) -> None:
        for c in columns:
            i = h.index(c)
            for r in rows:
                r[i] = rows[0][i]

    return fn


def _two_poses(h: list[str], rows: Rows) -> None:
    ist = h.index("status")
    for k, r in enumerate(rows):
        if k not in (len(rows) // 3, 2 * len(rows) // 3):
            r[h.index("x")] = r[h.index("y")] = r[h.index("theta")] = ""
            r[ist] = "missing"


def _zero(h: list[str], rows: Rows) -> None:
    for c in ("left", "right"):
        for r in rows:
            r[h.index(c)] = "0"


# name -> (schedule, edit of the folder, words the sentence must hold)
CASES = {
    "all-zero increments": (hold("mix", MIXED, 24), _edit("encoders.csv", _zero), "never change"),
    "one pose stamp repeated": (hold("mix", MIXED, 24), _edit("poses.csv", _same("t")), "distinct time"),
    "one encoder stamp repeated": (
        hold("mix", MIXED, 24),
        _edit("encoders.csv", _same("t")),
        "one time stamp",
    ),
    "a frozen pose stream": (hold("mix", MIXED, 24), _edit("poses.csv", _same("x", "y", "theta")), "frozen"),
    "two poses": (hold("mix", MIXED, 24), _edit("poses.csv", _two_poses), "only 2 camera pose"),
    "never turns": (straight(20.0), None, "only drove straight"),
    "only turns on the spot": (spin(20.0), None, "turned on the spot"),
    "a single turn direction": (
        make_path("circle", 30, load_profile("khepera2"), radius=0.15),
        None,
        "single curvature",
    ),
}


@pytest.fixture(scope="module")
def sessions(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("degenerate")
    out = {}
    for i, (name, (schedule, edit, _)) in enumerate(CASES.items()):
        folder = single_phase(base / f"case{i}", schedule, seed=i)
        if edit is not None:
            edit(folder)
        out[name] = folder
    return out


def _run(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    rc = main(list(args))
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.mark.parametrize("case", list(CASES))
def test_a_degenerate_session_is_exit_5_with_the_reason_for_every_method(
    sessions: dict[str, Path], case: str, capsys
) -> None:
    folder = sessions[case]
    rc, out, err = _run(capsys, "estimate", str(folder), "--json", "--no-write")
    obj = json.loads(out)
    message = obj["identifiability"]["message"]
    assert rc == 5 and obj["ok"] is False and obj["methods"] == {}, (case, rc, err)
    assert CASES[case][2] in message, message
    assert err.splitlines()[-1] == f"labtool: {message}" and "Traceback" not in err
    for method in METHODS:
        rc, _, err = _run(capsys, "estimate", str(folder), "--method", method, "--no-write")
        last = err.splitlines()[-1]
        assert "Traceback" not in err and last.startswith("labtool: "), (case, method, err)
        # The data's reason (5), or, for a method this kind of session cannot feed at all, what it needs (2).
        assert (rc == 5 and last == f"labtool: {message}") or (rc == 2 and "it needs" in last), (
            method,
            rc,
            last,
        )


def test_a_session_that_hardly_turned_is_said_to_be_weak(tmp_path: Path) -> None:
    """identifiability said "ok" on a recording with 1.3 rad of turning in all; now it says what is weak."""
    gentle = hold("gentle", [(0, 10, 11), (5, 11, 10), (10, 10, 10.6), (15, 10.6, 10)], 20)
    res = estimate_session(
        load(single_phase(tmp_path / "gentle", gentle, seed=2)), ["paper"], validation=False
    )
    turned = res.identifiability.motion["turn_left"] + res.identifiability.motion["turn_right"]
    assert turned < 6.28
    weak = res.identifiability.to_json()["weak"]
    assert any("the data are weak" in w and f"{turned:.1f} rad" in w for w in weak), weak
    assert any(w.startswith("the data are weak") for w in res.warnings)
