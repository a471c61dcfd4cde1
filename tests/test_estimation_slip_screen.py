"""The wild-frame screen knows slip (issue 20): a genuine pose whose difference from slip-free odometry
drifts fast is kept, a wild one is still dropped.

On a real skid-steer robot under motion capture 2259 of 5077 poses were judged wild and the estimate
refused; on a 4-wheel robot 195 genuine poses were dropped; lidar-odometry poses that drift lost up to
11 % (issue 23). The fixtures: a skid-steer robot whose turns slip by 1-10 %, varying within the turn,
seen by motion capture at 120 Hz with 0.2 mm of noise (`labtool.simulation.skid`), and poses whose
source drifts as a random walk in the turns (the odometry difference of a robot that slips a lot).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from labtool.estimation import estimate_session
from labtool.session.reader import load
from labtool.simulation import spoil
from labtool.simulation.sessions import SimulationConfig, simulate_session
from labtool.simulation.skid import SkidConfig, simulate_skid_session

MOCAP = {
    "camera_period": 1 / 120,
    "camera_jitter": 0.001,
    "sigma_xy": 0.0002,
    "sigma_theta": math.radians(0.1),
}
# 1 m/s, 2 rad/s spins, 1-10 % slip in turns varying at 2-6 Hz, encoder stamps off by up to 4 ms.
HARSH = {"speed": 1.0, "turn_rate": 2.0, "forward_slip": 1.0, "turn_slip": (0.01, 0.10), "stamp_error": 0.004}


def drift_in_turns(folder: Path, k: float, rng: np.random.Generator) -> None:
    """Poses whose source drifts in the turns: a random walk whose steps are k metres per radian turned."""

    def edit(h: list[str], rows: list[list[str]]) -> tuple[list[str], list[list[str]]]:
        ix, iy, ith = h.index("x"), h.index("y"), h.index("theta")
        th = np.unwrap([float(r[ith]) for r in rows])
        turned = np.abs(np.diff(th, prepend=th[0]))
        walk = np.cumsum(k * turned[:, None] * rng.standard_normal((len(rows), 2)), axis=0)
        for r, (dx, dy) in zip(rows, walk, strict=True):
            r[ix] = f"{float(r[ix]) + dx:.7f}"
            r[iy] = f"{float(r[iy]) + dy:.7f}"
        return h, rows

    spoil.rewrite_csv(folder, "poses.csv", edit)


def _truth(data) -> np.ndarray:
    t = data.manifest["simulation"]["true"]
    return np.array([t["r_right"], t["r_left"], t["wheelbase"]])


@pytest.mark.parametrize("seed", [0, 1])
def test_a_skid_steer_under_motion_capture_loses_no_pose(tmp_path: Path, seed: int) -> None:
    """53 and 93 of 4800 poses (1.1-1.9 %) were dropped as wild before; none now."""
    data = load(simulate_skid_session(tmp_path / "s", SkidConfig(seed=seed, **HARSH)))
    res = estimate_session(data, ["paper", "ml"], validation=False)
    assert res.ok, res.message
    assert res.checks["outlier_poses_dropped"] == 0 and res.checks["heading_flips_corrected"] == 0
    # Slip biases the estimate as it must (the robot goes less far and turns less than its wheels say:
    # smaller radii, a longer wheelbase), by no more than the slip.
    err = res.estimates["ml"].params.as_array() / _truth(data) - 1
    assert np.all((err[:2] > -0.03) & (err[:2] < 0)) and 0 < err[2] < 0.1


def test_wild_frames_are_still_found_on_a_skid_steer_that_slips(tmp_path: Path) -> None:
    folder = simulate_skid_session(tmp_path / "s", SkidConfig(seed=0, **HARSH))
    ok = spoil.ok_rows(folder)
    rows = [ok[i] for i in range(200, 4600, 400)]  # 11 thrown 5-50 mm, in turns and on straights
    thrown = spoil.throw_poses(
        folder, rows, np.geomspace(0.005, 0.05, len(rows)).tolist(), np.random.default_rng(3)
    )
    res = estimate_session(load(folder), ["paper"], validation=False)
    assert res.ok and res.checks["outlier_poses_dropped"] == len(thrown) == 11
    assert np.array_equal(np.sort(res.screened["outliers"]), np.sort([t for t, _ in thrown]))


@pytest.mark.parametrize(("lab", "k", "before"), [(MOCAP, 0.2, 213), ({}, 0.1, 18)])
def test_poses_whose_source_drifts_in_turns_are_kept(
    tmp_path: Path, lab: dict, k: float, before: int
) -> None:
    """The drift is a random walk: its steps move the track and stay, a wild frame jumps out and back.
    Before, 213 of 7200 motion-capture poses (3 %) and 18 of 1200 camera poses (1.5 %) were dropped."""
    folder = simulate_session(tmp_path / "s", SimulationConfig(duration=60, validation=0, seed=0, **lab))
    drift_in_turns(folder, k, np.random.default_rng(0))
    data = load(folder)
    res = estimate_session(data, ["paper", "ml"], validation=False)
    assert res.ok, res.message
    n = int(data.poses.is_ok.sum())
    assert res.checks["outlier_poses_dropped"] <= 0.005 * n < before


@pytest.mark.parametrize("lab", [{}, MOCAP])
def test_heavy_simulated_slip_loses_no_pose(tmp_path: Path, lab: dict) -> None:
    """`labtool simulate --slip 0.01` (ten times the bench's slip), at 20 Hz and as motion capture."""
    data = load(
        simulate_session(
            tmp_path / "s", SimulationConfig(duration=60, validation=0, seed=1, slip=0.01, **lab)
        )
    )
    res = estimate_session(data, ["ml"], validation=False)
    assert res.ok and res.checks["outlier_poses_dropped"] == 0
    est = res.estimates["ml"]
    assert np.all(np.abs(est.params.as_array() - _truth(data)) < 4 * est.std)
