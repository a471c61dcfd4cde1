"""Stage 4 of the preparation: what the camera and its recorder got wrong, found in every stretch.

First the recorder's faults (`recorder`: stamps repeated, poses resent, a
stream frozen), which are not measurements at all; then the camera's scales
against the encoders (`labtool.estimation.units`: a heading or position unit
error, judged before anything looks wild because of it); then the pose screen
(`screen`: heading flips, wild headings and positions), on all the stretches
of a group together, since its tolerances are the noise levels of the whole
group. What was found is counted in the group's stats (`checks` in the
results) and its times kept for tests and benchmarks.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from labtool.estimation.preparation.recorder import recorder_faults
from labtool.estimation.preparation.screen import PoseScreen, screen_poses
from labtool.estimation.preparation.stretches import Run, split_run
from labtool.estimation.units import Scales, measure_scales
from labtool.kinematics.params import Params

# Camera times of what the screen found, by kind (`TrackSet.screened`).
FOUND = ("flips_corrected", "flips_dropped", "outliers", "undecided", "frozen")


@dataclass
class ScreenedPoses:
    """A group's stretches after the recorder's faults, the screen's verdict on each, and the scales."""

    runs: list[Run]
    verdicts: list[PoseScreen]
    scales: Scales
    found: dict[str, np.ndarray]


def screen_runs(runs: list[Run], nominal: Params, stats: dict[str, float]) -> ScreenedPoses:
    """The pose stage on one group's stretches (see the module notes); counts go to `stats`."""
    kept: list[Run] = []
    frozen: list[np.ndarray] = []
    for run in runs:
        faults = recorder_faults(run.cam)
        stats["repeated_times"] += faults.repeated_times
        stats["repeated_poses"] += faults.repeated_poses
        stats["frozen_stretches"] += len(faults.frozen)
        stats["frozen_poses"] += faults.frozen_poses
        stats["frozen_seconds"] += faults.frozen_seconds
        frozen.append(np.array([a for a, _ in faults.frozen], dtype=float))
        pieces = [run if faults.keep.all() else replace(run, cam=run.cam.take(faults.keep))]
        for t_a, t_b in faults.frozen:  # a frozen stream is a gap: the stretch is cut there
            pieces = pieces[:-1] + split_run(pieces[-1], t_a, t_b) if pieces else []
        kept.extend(pieces)
    scales = measure_scales([r.cam for r in kept], nominal)
    verdicts = screen_poses([r.cam for r in kept], nominal)
    found: dict[str, list[np.ndarray]] = {k: [] for k in FOUND}
    for run, v in zip(kept, verdicts, strict=True):
        _count(run.cam.t, v, stats, found)
    found["frozen"] = frozen
    return ScreenedPoses(
        kept, verdicts, scales, {k: np.concatenate(v) if v else np.empty(0) for k, v in found.items()}
    )


def _count(t: np.ndarray, v: PoseScreen, stats: dict[str, float], found: dict[str, list[np.ndarray]]) -> None:
    stats["heading_flips_corrected"] += int(v.corrected.sum())
    stats["heading_flips_dropped"] += int(v.flips_dropped.sum())
    # How often the tracker swapped the LEDs: runs of flipped frames, not their number.
    stats["heading_flip_runs"] += int(np.count_nonzero(np.diff(v.flipped.astype(np.int8), prepend=0) == 1))
    stats["heading_flips_unconfirmed"] += int(v.unconfirmed.sum())
    stats["undecided_headings_dropped"] += int(v.undecided_dropped.sum())
    stats["wild_headings"] += int((v.wild_heading & ~v.flipped).sum())
    stats["outlier_poses_dropped"] += int(v.outliers.sum())
    found["flips_corrected"].append(t[v.corrected])
    found["flips_dropped"].append(t[v.flips_dropped])
    found["outliers"].append(t[v.outliers])
    found["undecided"].append(t[v.undecided_dropped])


def screen_warnings(stats: dict[str, float]) -> list[str]:
    """One sentence per kind of camera or recorder fault the stage found and repaired, naming it.

    (Encoder glitches are the whole session's, so `checks.glitch_warning` words them.)
    """
    out = []
    corrected, dropped = int(stats["heading_flips_corrected"]), int(stats["heading_flips_dropped"])
    if corrected or dropped:
        out.append(
            f"{corrected + dropped} camera heading(s) were 180 degrees off (the tracker swapped the marker's "
            f"front and back LEDs): {corrected} corrected, {dropped} dropped because the position was wrong "
            "too"
        )
    undecided = int(stats["undecided_headings_dropped"])
    if undecided:
        out.append(
            f"{undecided} camera pose(s) seen only briefly between camera gaps were dropped: too few frames "
            "for the positions to tell the marker's front from its back, and the robot turned too much "
            "while the camera was blind to carry the heading over from the frames around (a tracker that "
            "has just found the LEDs again often swaps them)"
        )
    repeats = int(stats["repeated_times"])
    if repeats:
        out.append(
            f"{repeats} camera pose(s) repeat the time of the one before them and were left out; "
            "check the camera's timestamps"
        )
    resent = int(stats["repeated_poses"] - stats["frozen_poses"])
    if resent:
        out.append(
            f"{resent} camera pose(s) repeat the pose before them exactly, at a new time, while the wheels "
            "turned (a recorder that resends its last pose) and were left out"
        )
    frozen = int(stats["frozen_stretches"])
    if frozen:
        out.append(
            f"the camera poses froze {frozen} time(s), {stats['frozen_seconds']:.1f} s in all, while the "
            "wheels turned (a motion-capture system that lost the body and kept sending its last pose): "
            "cut there as camera gaps, the data on either side fitted as separate stretches"
        )
    wild = int(stats["outlier_poses_dropped"])
    if wild:
        out.append(
            f"{wild} camera pose(s) were far from where the encoders put the robot and were dropped (wild "
            "frames: a reflection, another marker, a tracker that lost the LEDs), not a wiring fault"
        )
    return out
