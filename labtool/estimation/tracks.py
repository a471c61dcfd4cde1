"""Synchronised stretches of encoder and camera data: the input of every trajectory estimator.

A *track* is a stretch of one phase in which the encoder stream has no gap and
the camera headings can be unwrapped without doubt. Estimators never see raw
rows: poses whose status is not ``ok`` are dropped, encoder gaps split tracks
(a gap is never bridged, as `labtool.estimation.sync.interpolate_counts` promises), and
wheel angles are interpolated at the camera times.

Headings are unwrapped *with the encoders*: the tracker's heading minus the
turning predicted by the nominal parameters changes slowly (by the few percent
the nominal values are off), so unwrapping that difference and adding the
prediction back is right even across a camera gap that hid more than pi of
turning, where a plain ``np.unwrap`` silently loses a turn. The same slowly
varying difference exposes samples whose heading jumps by about pi (front and
back LEDs confused), which are dropped with a warning instead of being fitted.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from labtool.estimation.stats import moving_median
from labtool.estimation.sync import interpolate_counts
from labtool.kinematics.odometry import wheel_angles
from labtool.kinematics.params import Params
from labtool.session.data import EncoderData, Phase, SessionData

DEFAULT_MAX_GAP = 0.25  # s; the default of interpolate_counts, written down once here
MIN_TRACK_POSES = 5
# Columns with wheel speeds (encoder ticks per second) for sessions that carry velocities (Sect. 3.3).
SPEED_COLUMNS = ("speed_left", "speed_right")
# The nominal parameters are assumed within this fraction of the truth when unwrapping across gaps.
NOMINAL_TOLERANCE = 0.1


def wrap_angle(a: np.ndarray | float) -> np.ndarray:
    """Angles on [-pi, pi)."""
    return (np.asarray(a, dtype=float) + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True)
class WheelAngles:
    """Continuous wheel angles (rad) at encoder times, from counts or from integrated speeds."""

    t: np.ndarray
    right: np.ndarray
    left: np.ndarray
    source: str  # "counts" or "speeds"

    def window(self, t0: float, t1: float) -> WheelAngles:
        keep = (self.t >= t0) & (self.t <= t1)
        return WheelAngles(self.t[keep], self.right[keep], self.left[keep], self.source)

    @property
    def moves(self) -> bool:
        """Whether the wheels turned at all (a velocity-only session may carry constant counts)."""
        return bool(self.t.size > 1 and (np.ptp(self.right) > 0 or np.ptp(self.left) > 0))


def angles_from_counts(encoders: EncoderData, ticks_per_rev: float) -> WheelAngles:
    return WheelAngles(
        encoders.t,
        wheel_angles(encoders.right, ticks_per_rev),
        wheel_angles(encoders.left, ticks_per_rev),
        "counts",
    )


def has_speeds(encoders: EncoderData) -> bool:
    return all(c in encoders.extra for c in SPEED_COLUMNS)


def angles_from_speeds(
    encoders: EncoderData, ticks_per_rev: float, max_gap: float = DEFAULT_MAX_GAP
) -> WheelAngles:
    """Wheel speeds (ticks/s) integrated to angles with the trapezoid rule (paper Sect. 3.3).

    Across an encoder gap the integral is unknown; the integration goes on with
    zero travel and the gap itself is masked later by the track builder, so no
    estimator ever uses an angle difference that spans it.
    """
    t = encoders.t
    k = 2.0 * math.pi / ticks_per_rev
    out = []
    for column in ("speed_right", "speed_left"):
        w = np.nan_to_num(np.asarray(encoders.extra[column], dtype=float)) * k
        dt = np.diff(t)
        inc = 0.5 * (w[1:] + w[:-1]) * dt
        inc[dt > max_gap] = 0.0
        out.append(np.concatenate(([0.0], np.cumsum(inc))))
    return WheelAngles(t, out[0], out[1], "speeds")


@dataclass(frozen=True)
class Track:
    """Encoder grid and the ok camera samples of one gap-free stretch; headings unwrapped."""

    phase: str
    enc_t: np.ndarray
    enc_r: np.ndarray
    enc_l: np.ndarray
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    phi_r: np.ndarray
    phi_l: np.ndarray

    def __len__(self) -> int:
        return int(self.t.size)

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0]) if self.t.size else 0.0

    def cut(self, keep: np.ndarray) -> Track:
        """The same track with only some camera samples (the encoder grid is kept whole)."""
        return Track(
            self.phase,
            self.enc_t,
            self.enc_r,
            self.enc_l,
            self.t[keep],
            self.x[keep],
            self.y[keep],
            self.theta[keep],
            self.phi_r[keep],
            self.phi_l[keep],
        )

    def between(self, t0: float, t1: float) -> Track | None:
        """The part of the track inside [t0, t1] (encoders and camera), or None if too short."""
        cam = (self.t >= t0) & (self.t <= t1)
        enc = (self.enc_t >= t0) & (self.enc_t <= t1)
        if cam.sum() < MIN_TRACK_POSES or enc.sum() < 2:
            return None
        sub = self.cut(cam)
        keep_cam = (sub.t >= self.enc_t[enc][0]) & (sub.t <= self.enc_t[enc][-1])
        sub = sub.cut(keep_cam)
        if len(sub) < MIN_TRACK_POSES:
            return None
        return Track(
            self.phase,
            self.enc_t[enc],
            self.enc_r[enc],
            self.enc_l[enc],
            sub.t,
            sub.x,
            sub.y,
            sub.theta,
            sub.phi_r,
            sub.phi_l,
        )


@dataclass
class TrackSet:
    """The tracks of some phases, with what was dropped on the way and why."""

    tracks: list[Track]
    nominal: Params
    source: str
    warnings: list[str] = field(default_factory=list)
    stats: dict[str, float] = field(default_factory=dict)

    @property
    def n_poses(self) -> int:
        return sum(len(t) for t in self.tracks)

    @property
    def n_increments(self) -> int:
        return sum(max(len(t) - 1, 0) for t in self.tracks)

    @property
    def duration(self) -> float:
        return sum(t.duration for t in self.tracks)

    def subset(self, tracks: list[Track]) -> TrackSet:
        return TrackSet(tracks, self.nominal, self.source, list(self.warnings), dict(self.stats))

    @property
    def instrument_lag(self) -> int:
        """Camera samples between increments that share no encoder reading (see stats.fit_increments).

        Linear interpolation ties a camera sample to the two encoder readings
        around it; three encoder periods of separation leave a margin for jitter.
        """
        cam = (
            np.concatenate([np.diff(t.t) for t in self.tracks if len(t) > 1]) if self.tracks else np.empty(0)
        )
        enc = (
            np.concatenate([np.diff(t.enc_t) for t in self.tracks if t.enc_t.size > 1]) if self.tracks else []
        )
        if len(cam) == 0 or len(enc) == 0:
            return 2
        return max(2, math.ceil(3.0 * float(np.median(enc)) / float(np.median(cam))) + 1)


def _runs(t: np.ndarray, max_gap: float) -> list[tuple[int, int]]:
    """[start, stop) index ranges of a time series with no step longer than max_gap."""
    if t.size == 0:
        return []
    breaks = np.flatnonzero(np.diff(t) > max_gap) + 1
    starts = np.concatenate(([0], breaks))
    stops = np.concatenate((breaks, [t.size]))
    return [(int(a), int(b)) for a, b in zip(starts, stops, strict=True) if b - a >= 2]


def build_tracks(
    data: SessionData,
    phases: Sequence[Phase],
    wheels: WheelAngles,
    *,
    max_gap: float = DEFAULT_MAX_GAP,
) -> TrackSet:
    """Tracks of the given phases from the session's ok poses and the given wheel angles."""
    nominal = data.nominal
    warnings: list[str] = []
    stats = {
        "poses": 0,
        "poses_ok": 0,
        "poses_used": 0,
        "encoder_gaps": 0,
        "headings_wrapped": 0,
        "heading_flips": 0,
        "hidden_turns": 0,
        "heading_splits": 0,
    }
    tracks: list[Track] = []
    poses = data.poses
    # An ok pose stamped at the time of the ok pose before it adds no increment (and a zero time
    # step breaks the fits): the first pose at each time is used, the repeats are left out.
    usable = poses.is_ok.copy()
    ok_rows = np.flatnonzero(usable)
    repeats = ok_rows[1:][np.diff(poses.t[ok_rows]) <= 0]
    usable[repeats] = False
    if repeats.size:
        warnings.append(
            f"{repeats.size} camera poses repeat the time of the one before them and were left out; "
            "check the camera's timestamps"
        )
    for phase in phases:
        in_phase = (poses.t >= phase.t0) & (poses.t <= phase.t1)
        stats["poses"] += int(in_phase.sum())
        ok = in_phase & usable
        stats["poses_ok"] += int(ok.sum())
        w = wheels.window(phase.t0, phase.t1)
        runs = _runs(w.t, max_gap)
        stats["encoder_gaps"] += int(np.count_nonzero(np.diff(w.t) > max_gap))
        for a, b in runs:
            et, er, el = w.t[a:b], w.right[a:b], w.left[a:b]
            cam = ok & (poses.t >= et[0]) & (poses.t <= et[-1])
            if cam.sum() < MIN_TRACK_POSES:
                continue
            ct = poses.t[cam]
            counts, valid = interpolate_counts(et, np.column_stack([er, el]), ct, max_gap=max_gap)
            ct = ct[valid]
            raw = poses.theta[cam][valid]
            px, py = poses.x[cam][valid], poses.y[cam][valid]
            pr, pl = counts[valid, 0], counts[valid, 1]
            for piece in _unwrap_headings(ct, raw, pr, pl, nominal, stats, warnings):
                if piece.sum() < MIN_TRACK_POSES:
                    continue
                theta = _guided_unwrap(raw[piece], pr[piece], pl[piece], nominal)
                tracks.append(
                    Track(
                        phase.name, et, er, el, ct[piece], px[piece], py[piece], theta, pr[piece], pl[piece]
                    )
                )
    stats["poses_used"] = sum(len(t) for t in tracks)
    if stats["poses"] and stats["poses_ok"] < stats["poses"]:
        lost = stats["poses"] - stats["poses_ok"]
        if lost > 0.2 * stats["poses"]:
            warnings.append(
                f"{lost} of {stats['poses']} camera poses are missing or rejected; check the lighting and "
                "the marker if this is more than a few percent"
            )
    return TrackSet(tracks, nominal, wheels.source, warnings, stats)


def _nominal_turn(pr: np.ndarray, pl: np.ndarray, nominal: Params) -> np.ndarray:
    return nominal.alpha_right * pr + nominal.alpha_left * pl


def _guided_unwrap(raw: np.ndarray, pr: np.ndarray, pl: np.ndarray, nominal: Params) -> np.ndarray:
    pred = _nominal_turn(pr, pl, nominal)
    q = np.unwrap(wrap_angle(raw - pred))
    return q + pred


def _unwrap_headings(
    t: np.ndarray,
    raw: np.ndarray,
    pr: np.ndarray,
    pl: np.ndarray,
    nominal: Params,
    stats: dict[str, float],
    warnings: list[str],
) -> list[np.ndarray]:
    """Boolean masks of the pieces that can be unwrapped; flips dropped, doubtful gaps split."""
    n = t.size
    if n == 0:
        return []
    stats["headings_wrapped"] += int(np.count_nonzero(np.abs(np.diff(raw)) > math.pi))
    pred = _nominal_turn(pr, pl, nominal)
    q = np.unwrap(wrap_angle(raw - pred))
    # A sample whose heading is ~pi away from its neighbours' (after removing the turning) is a flip.
    med = moving_median(q, min(9, n))
    flip = np.abs(q - med) > 0.5 * math.pi
    if flip.any():
        stats["heading_flips"] += int(flip.sum())
        if flip.sum() > 0.2 * n:
            warnings.append(
                f"{int(flip.sum())} of {n} camera headings disagree with the encoders by more than 90 "
                "degrees; the front and back of the marker may be swapped, or the encoders do not belong to "
                "this robot"
            )
    keep = ~flip
    idx = np.flatnonzero(keep)
    masks: list[np.ndarray] = []
    if idx.size == 0:
        return masks
    turn = np.abs(np.diff(pred[idx]))
    hidden = turn > math.pi
    doubtful = turn * NOMINAL_TOLERANCE > 0.5 * math.pi
    if hidden.any():
        stats["hidden_turns"] += int(hidden.sum())
        worst = int(np.argmax(turn))
        lost = t[idx[worst + 1]] - t[idx[worst]]
        warnings.append(
            f"the camera lost the robot for {lost:.1f} s at t = {t[idx[worst]]:.1f} s while it turned about "
            f"{math.degrees(turn[worst]):.0f} degrees; the heading was unwrapped with the encoders"
        )
    cuts = np.flatnonzero(doubtful) + 1
    stats["heading_splits"] += int(cuts.size)
    for piece in np.split(idx, cuts):
        mask = np.zeros(n, dtype=bool)
        mask[piece] = True
        masks.append(mask)
    if cuts.size:
        warnings.append(
            f"{cuts.size} camera gap(s) hid too much turning to unwrap the heading safely; the data on "
            "either side were fitted as separate stretches"
        )
    return masks


def windows(tracks: list[Track], seconds: float | None) -> list[Track]:
    """Tracks cut into pieces of at most `seconds` (each piece then gets its own initial pose)."""
    if not seconds or seconds <= 0:
        return list(tracks)
    out: list[Track] = []
    for t in tracks:
        if t.duration <= seconds * 1.5:
            out.append(t)
            continue
        n = max(1, round(t.duration / seconds))
        edges = np.linspace(t.t[0], t.t[-1], n + 1)
        for a, b in itertools.pairwise(edges):
            piece = t.between(a, b)
            if piece is not None:
                out.append(piece)
    return out
