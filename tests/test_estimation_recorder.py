"""Recorders as they are (issue 21): stamps repeated, poses resent, a frozen stream.

A session written by the simulator, then doctored as a real recorder writes one: after 85 % of
the rows the same pose again (46 % of the rows then repeat the one before), 1589 of those resends
at the stamp of their original, and for 41 s the pose of the moment the body was lost, resent at
every stamp while the robot drove on.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from labtool.estimation import estimate_session
from labtool.estimation.preparation.recorder import recorder_faults
from labtool.estimation.preparation.stretches import Stretch
from labtool.session.reader import load

FREEZE = (60.0, 101.0)
SAME_STAMP = 1589


def _doctor(folder: Path, seed: int = 0) -> dict[str, int]:
    """Rewrite poses.csv with resends, repeated stamps and a frozen stretch; what was done."""
    path = folder / "poses.csv"
    head, *lines = path.read_text().splitlines()
    rows = [line.split(",") for line in lines]
    t = np.array([float(r[0]) for r in rows])
    frozen = np.flatnonzero((t >= FREEZE[0]) & (t <= FREEZE[1]))
    for i in frozen[1:]:
        rows[i][1:4] = rows[frozen[0]][1:4]
    rng = np.random.default_rng(seed)
    picked = np.flatnonzero(rng.random(len(rows) - 1) < 0.85)
    same = set(rng.choice(picked, size=SAME_STAMP, replace=False).tolist())
    resend = set(picked.tolist())
    out = []
    for k, r in enumerate(rows):
        out.append(r)
        if k in resend:
            stamp = r[0] if k in same else f"{(float(r[0]) + float(rows[k + 1][0])) / 2:.6f}"
            out.append([stamp, *r[1:]])
    path.write_text("\n".join([head, *(",".join(r) for r in out)]) + "\n")
    return {"rows": len(out), "resent": len(out) - len(rows), "frozen": int(frozen.size - 1)}


def test_a_recorder_that_resends_repeats_stamps_and_freezes_gives_the_clean_estimate(make_session):
    clean = make_session("clean", duration=200.0, validation=0.0, seed=4)
    spoilt = shutil.copytree(clean, clean.with_name("spoilt"))
    done = _doctor(spoilt)
    assert done["resent"] / done["rows"] > 0.45  # 46 % of the rows repeat the pose before them
    before = estimate_session(load(clean), ["ml", "paper"], validation=False)
    after = estimate_session(load(spoilt), ["ml", "paper"], validation=False)
    assert after.ok, after.message
    c = after.checks
    assert c["frozen_stretches"] == 1 and abs(c["frozen_seconds"] - (FREEZE[1] - FREEZE[0])) < 0.1
    # Every resend at its original's stamp but those a phase's ends leave out, and no more.
    assert SAME_STAMP - 3 <= c["repeated_times_dropped"] <= SAME_STAMP
    assert c["repeated_poses_dropped"] >= done["resent"] - SAME_STAMP + done["frozen"] - 3
    assert after.data["tracks"] == 2  # cut at the frozen stretch, as at a gap
    assert after.data["poses_used"] == before.data["poses_used"] - done["frozen"]
    assert c["outlier_poses_dropped"] == 0 and c["heading_flips_corrected"] == 0
    assert not any("wild" in w or "180 degrees" in w for w in after.warnings), after.warnings
    assert any("froze 1 time(s), 41.0 s" in w for w in after.warnings)
    for name in ("ml", "paper"):
        a, b = after.estimates[name], before.estimates[name]
        off = np.abs(a.params.as_array() - b.params.as_array()) / b.std
        assert np.all(off < 0.8), (name, off)  # 80 % of the poses, so about 0.5 std apart


def _stretch(x: np.ndarray, t: np.ndarray, wheels: np.ndarray) -> Stretch:
    return Stretch(t, x, np.zeros_like(x), np.zeros_like(x), wheels, wheels)


def test_the_recorder_screen_keeps_a_robot_at_rest_and_cuts_only_long_freezes():
    t = np.arange(20) * 0.05
    x = np.arange(20) * 0.01
    wheels = np.arange(20) * 0.1
    x[3] = x[2]  # a resend while driving: left out
    t[6] = t[5]  # a repeated stamp: left out
    wheels[9:12] = wheels[8]
    x[9:12] = x[8]  # at rest: the same pose is right
    x[13:19] = x[12]  # frozen for 6 frames while driving: a gap
    f = recorder_faults(_stretch(x, t, wheels))
    assert f.repeated_times == 1 and f.repeated_poses == 7
    assert np.flatnonzero(~f.keep).tolist() == [3, 6, 13, 14, 15, 16, 17, 18]
    assert f.frozen == [(t[12], t[19])] and f.frozen_poses == 6
    assert abs(f.frozen_seconds - (t[18] - t[12])) < 1e-12
