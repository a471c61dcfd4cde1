"""Stage 3 of the preparation: each phase cut where the encoder stream has a gap, and the camera
samples inside each stretch, with the wheel angles interpolated at their times.

A stretch is never bridged: an encoder interval longer than `max_gap`, or one
the encoder screen broke at a glitch that stays, ends it (`sync.interpolate_counts`
promises no extrapolation and no bridging). Poses whose status is not `ok` are
left out here; everything else the camera got wrong is the pose stage's.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from labtool.estimation.preparation.encoders import Glitch
from labtool.estimation.preparation.wheels import WheelAngles
from labtool.estimation.sync import interpolate_counts
from labtool.estimation.tracks import MIN_TRACK_POSES
from labtool.session.data import Phase, SessionData


@dataclass
class Stretch:
    """The camera samples of one gap-free encoder stretch, with the wheel angles at their times."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray  # as recorded
    phi_r: np.ndarray
    phi_l: np.ndarray

    def take(self, keep: np.ndarray) -> Stretch:
        return Stretch(
            self.t[keep], self.x[keep], self.y[keep], self.theta[keep], self.phi_r[keep], self.phi_l[keep]
        )


@dataclass
class Run:
    """One gap-free encoder stretch of a phase, with the camera samples inside it."""

    phase: str
    enc_t: np.ndarray
    enc_r: np.ndarray
    enc_l: np.ndarray
    cam: Stretch


def cut_at_gaps(
    data: SessionData,
    phases: Sequence[Phase],
    wheels: WheelAngles,
    stats: dict[str, float],
    *,
    max_gap: float,
    tol: float,
) -> tuple[list[Run], tuple[Glitch, ...]]:
    """Per phase, the encoder stretches without gaps or glitches and the ok camera samples inside.

    `tol`: how far outside a phase a sample still counts as in it (`boundary_tolerance`).
    """
    poses = data.poses
    runs: list[Run] = []
    glitches: list[Glitch] = []
    for phase in phases:
        in_phase = (poses.t >= phase.t0 - tol) & (poses.t <= phase.t1 + tol)
        stats["poses"] += int(in_phase.sum())
        ok = in_phase & poses.is_ok
        stats["poses_ok"] += int(ok.sum())
        w = wheels.window(phase.t0 - tol, phase.t1 + tol)
        glitches.extend(w.glitches)
        stats["encoder_gaps"] += int(np.count_nonzero(np.diff(w.t) > max_gap))
        for a, b in _spans(w.t, max_gap, w.breaks):
            et, er, el = w.t[a:b], w.right[a:b], w.left[a:b]
            cam = ok & (poses.t >= et[0]) & (poses.t <= et[-1])
            if cam.sum() < MIN_TRACK_POSES:
                continue
            ct = poses.t[cam]
            counts, valid = interpolate_counts(et, np.column_stack([er, el]), ct, max_gap=max_gap)
            stretch = Stretch(
                ct[valid],
                poses.x[cam][valid],
                poses.y[cam][valid],
                poses.theta[cam][valid],
                counts[valid, 0],
                counts[valid, 1],
            )
            runs.append(Run(phase.name, et, er, el, stretch))
    return runs, tuple(glitches)


def split_run(run: Run, t_a: float, t_b: float) -> list[Run]:
    """The run cut at a camera gap from t_a to t_b (the last sample before it, the first after it):
    the part before and the part after, each with the encoder readings that cover its samples, and
    each only if it keeps MIN_TRACK_POSES samples."""
    e, cam = run.enc_t, run.cam
    ia = int(np.searchsorted(e, t_a, "left"))  # the first reading at or after t_a
    ib = int(np.searchsorted(e, t_b, "right")) - 1  # the last reading at or before t_b
    pieces = (
        (slice(0, ia + 1), cam.t <= t_a),
        (slice(max(ib, 0), e.size), cam.t >= t_b),
    )
    out = []
    for enc, samples in pieces:
        if np.count_nonzero(samples) >= MIN_TRACK_POSES and e[enc].size >= 2:
            out.append(Run(run.phase, e[enc], run.enc_r[enc], run.enc_l[enc], cam.take(samples)))
    return out


def _spans(t: np.ndarray, max_gap: float, breaks: np.ndarray | None = None) -> list[tuple[int, int]]:
    """[start, stop) index ranges of a time series with no step longer than max_gap and no break."""
    if t.size == 0:
        return []
    cut = np.diff(t) > max_gap
    if breaks is not None:
        cut |= breaks[:-1]
    starts = np.concatenate(([0], np.flatnonzero(cut) + 1))
    stops = np.concatenate((starts[1:], [t.size]))
    return [(int(a), int(b)) for a, b in zip(starts, stops, strict=True) if b - a >= 2]


def lost_warning(stats: dict[str, float]) -> list[str]:
    """The sentence when many poses of the phases were not `ok` (missing or rejected by the tracker)."""
    if stats["poses"] and stats["poses_ok"] < stats["poses"]:
        lost = stats["poses"] - stats["poses_ok"]
        if lost > 0.2 * stats["poses"]:
            return [
                f"{lost} of {stats['poses']} camera poses are missing or rejected; check the lighting and "
                "the marker if this is more than a few percent"
            ]
    return []


def printed_step(t: np.ndarray) -> float:
    """The last printed digit of times read from a CSV file: 1e-4 for '159.1000', 0 for full floats.

    Another tool may print its times to four decimals while its manifest holds the phase boundaries
    as full floats (159.100000000002): read as written, the pose printed at the boundary would lie
    outside the phase.
    """
    t = np.asarray(t, dtype=float)
    t = t[np.isfinite(t)]
    if t.size == 0:
        return 0.0
    top = float(np.max(np.abs(t)))
    head = t[:1000]  # a digit that the first times already need is needed: only then are all looked at
    for decimals in range(10):
        scale = 10.0**decimals
        if top * scale > 1e12:  # beyond this a float cannot tell the digits apart
            break
        if _printed_to(head, scale) and _printed_to(t, scale):
            return 1.0 / scale
    return 0.0


def _printed_to(t: np.ndarray, scale: float) -> bool:
    s = t * scale
    return bool(np.all(np.abs(s - np.round(s)) <= 1e-6))


def boundary_tolerance(data: SessionData) -> float:
    """How far a sample may lie outside a phase boundary and still count as at it: half the last
    printed digit of the session's times (of poses and encoders, the coarser)."""
    return 0.5 * max(printed_step(data.poses.t), printed_step(data.encoders.t))
