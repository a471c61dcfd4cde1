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
turning, where a plain ``np.unwrap`` silently loses a turn. Before that,
`labtool.estimation.screening` finds what a real tracker and link get wrong:
headings pi off (front and back LEDs confused: corrected, or dropped when the
position is wrong too), wild positions and headings (dropped), and encoder
readings that jump faster than the wheels can turn (dropped, or the stream
cut there). What was found is counted in `TrackSet.stats` and its times kept
in `TrackSet.screened`.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from labtool.estimation.screening import Glitch, PoseScreen, Stretch, screen_encoders, screen_poses
from labtool.estimation.stats import median, wrap_angle
from labtool.estimation.sync import interpolate_counts
from labtool.estimation.units import Scales, measure_scales
from labtool.kinematics.marker import MarkerMount
from labtool.kinematics.odometry import wheel_angles
from labtool.kinematics.params import Params
from labtool.session.data import EncoderData, Phase, SessionData
from labtool.session.pose_source import PoseSource

DEFAULT_MAX_GAP = 0.25  # s; the default of interpolate_counts, written down once here
MIN_TRACK_POSES = 5
CAMERA_GAP_FRAMES = 3.0  # a camera step longer than this many typical frames is a gap (`increment_tracks`)
MIN_INCREMENT = 0.05  # s: the increments of paper, four_param and rls span about this at least
# Columns with wheel speeds (encoder ticks per second) for sessions that carry velocities (Sect. 3.3).
SPEED_COLUMNS = ("speed_left", "speed_right")
# The nominal parameters are assumed within this fraction of the truth when unwrapping across gaps.
NOMINAL_TOLERANCE = 0.1


__all__ = ["wrap_angle"]  # re-exported: callers take it from here with the tracks


@dataclass(frozen=True)
class WheelAngles:
    """Continuous wheel angles (rad) at encoder times, from counts or from integrated speeds."""

    t: np.ndarray
    right: np.ndarray
    left: np.ndarray
    source: str  # "counts" or "speeds"
    breaks: np.ndarray | None = None  # per reading: the interval to the next one must not be bridged
    glitches: tuple[Glitch, ...] = ()  # encoder glitches found (and left out) in the readings
    tick: float = 0.0  # rad: one count of the counters (0 for integrated speeds, which have none)

    def window(self, t0: float, t1: float) -> WheelAngles:
        keep = (self.t >= t0) & (self.t <= t1)
        breaks = None if self.breaks is None else self.breaks[keep]
        glitches = tuple(g for g in self.glitches if t0 <= g.t <= t1)
        return WheelAngles(
            self.t[keep], self.right[keep], self.left[keep], self.source, breaks, glitches, self.tick
        )

    @property
    def moves(self) -> bool:
        """Whether the wheels turned at all (a velocity-only session may carry constant counts)."""
        return bool(self.t.size > 1 and (np.ptp(self.right) > 0 or np.ptp(self.left) > 0))


def angles_from_counts(encoders: EncoderData, ticks_per_rev: float) -> WheelAngles:
    """Wheel angles from the counts, encoder glitches left out (`screening.screen_encoders`)."""
    screen = screen_encoders(encoders.t, encoders.left, encoders.right)
    keep = screen.keep
    return WheelAngles(
        encoders.t[keep],
        wheel_angles(encoders.right[keep], ticks_per_rev),
        wheel_angles(encoders.left[keep], ticks_per_rev),
        "counts",
        screen.breaks if screen.glitches else None,
        screen.glitches,
        2.0 * math.pi / ticks_per_rev,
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

    def cut(self, keep: np.ndarray | slice) -> Track:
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
        """The part of the track inside [t0, t1] (encoders and camera), or None if too short.

        Both time series are in order (as a track is built), so the part is a slice of each, found
        by binary search: views, not copies (cross-validation and windows cut an hour many times).
        """
        e0, e1 = int(np.searchsorted(self.enc_t, t0, "left")), int(np.searchsorted(self.enc_t, t1, "right"))
        c0, c1 = int(np.searchsorted(self.t, t0, "left")), int(np.searchsorted(self.t, t1, "right"))
        if c1 - c0 < MIN_TRACK_POSES or e1 - e0 < 2:
            return None
        # The camera samples within the encoder readings kept (none is extrapolated).
        c0 = max(c0, int(np.searchsorted(self.t, self.enc_t[e0], "left")))
        c1 = min(c1, int(np.searchsorted(self.t, self.enc_t[e1 - 1], "right")))
        if c1 - c0 < MIN_TRACK_POSES:
            return None
        cam, enc = slice(c0, c1), slice(e0, e1)
        return Track(
            self.phase,
            self.enc_t[enc],
            self.enc_r[enc],
            self.enc_l[enc],
            self.t[cam],
            self.x[cam],
            self.y[cam],
            self.theta[cam],
            self.phi_r[cam],
            self.phi_l[cam],
        )


@dataclass
class TrackSet:
    """The tracks of some phases, with what was dropped on the way and why."""

    tracks: list[Track]
    nominal: Params
    source: str
    warnings: list[str] = field(default_factory=list)
    stats: dict[str, float] = field(default_factory=dict)
    # Camera times of what the screen found: "flips_corrected", "flips_dropped", "outliers",
    # "undecided" (short segments whose front and back nothing could tell); and
    # the encoder glitches. For tests and benchmarks that check them against what was spoilt.
    screened: dict[str, np.ndarray] = field(default_factory=dict)
    glitches: tuple[Glitch, ...] = ()
    # Results that several methods compute alike on these tracks (paper's step 1 and projections for
    # paper and four_param); never carried over to a subset.
    cache: dict[object, object] = field(default_factory=dict, repr=False, compare=False)
    # The marker the tracker was told about: the camera poses are of the point it put at the axle.
    marker: MarkerMount = field(default_factory=MarkerMount)
    # The camera's heading and position scales against the encoders (`labtool.estimation.units`).
    scales: Scales = field(default_factory=Scales)
    tick: float = 0.0  # rad: one count of the encoders (`WheelAngles.tick`)
    pose_source: PoseSource = field(default_factory=PoseSource)  # what recorded the poses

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
        return TrackSet(
            tracks,
            self.nominal,
            self.source,
            list(self.warnings),
            dict(self.stats),
            self.screened,
            self.glitches,
            marker=self.marker,
            scales=self.scales,
            tick=self.tick,
            pose_source=self.pose_source,
        )

    @property
    def increment_tracks(self) -> list[Track]:
        """The tracks cut where the camera lost the robot for more than CAMERA_GAP_FRAMES frames: for the
        methods that regress increments between successive camera samples (paper, four_param, rls).

        An increment across a camera gap spans many frames of motion, so its regressor is many times
        the others', and as the instrument of the rows `lag` away it weighs their noise that many
        times: four 1 s gaps in 100 s took paper's standard deviations from 0.11 % to 1 %. Cut
        there, each side is a stretch of its own (one increment lost per gap); ml, which
        dead-reckons across a gap, keeps the tracks whole. The camera samples are views, and the
        encoder grid is kept whole, as `Track.cut` does. Kept in `cache`.

        A camera faster than 20 Hz is read every few frames, so that an increment spans about
        MIN_INCREMENT: the heading and position noise of each sample is the same at any rate while
        the motion in an increment shrinks with it, and paper's standard deviations at 60 Hz were
        4.6 times those at 20 Hz (of a session three times as rich). Read every third frame, they
        are the 20 Hz ones. At 20 Hz and below every frame is used.
        """
        if "increment_tracks" not in self.cache:
            self.cache["increment_tracks"] = self._increment_tracks()
        return self.cache["increment_tracks"]  # type: ignore[return-value]

    def _increment_tracks(self) -> list[Track]:
        steps = [np.diff(t.t) for t in self.tracks if len(t) > 1]
        if not steps:
            return list(self.tracks)
        frame = float(median(np.concatenate(steps)))
        longest = CAMERA_GAP_FRAMES * frame
        stride = camera_stride(frame)
        out = []
        for t in self.tracks:
            cuts = np.flatnonzero(np.diff(t.t) > longest) + 1
            bounds = [0, *cuts.tolist(), len(t)]
            out.extend(t.cut(slice(a, b, stride)) for a, b in itertools.pairwise(bounds) if b - a > stride)
        return out

    @property
    def instrument_lag(self) -> int:
        """Camera samples between increments that share no encoder reading (see stats.fit_increments).

        Linear interpolation ties a camera sample to the two encoder readings
        around it; three encoder periods of separation leave a margin for jitter.
        Kept in `cache`: paper, four_param and rls each ask, on every cross-validation fold too.
        """
        if "instrument_lag" not in self.cache:
            self.cache["instrument_lag"] = self._instrument_lag()
        return self.cache["instrument_lag"]  # type: ignore[return-value]

    def _instrument_lag(self) -> int:
        # Counted in the increments the methods fit: those of `increment_tracks`.
        rows = self.increment_tracks
        cam = np.concatenate([np.diff(t.t) for t in rows if len(t) > 1]) if rows else np.empty(0)
        enc = (
            np.concatenate([np.diff(t.enc_t) for t in self.tracks if t.enc_t.size > 1]) if self.tracks else []
        )
        if len(cam) == 0 or len(enc) == 0:
            return 2
        return instrument_lag_of(float(median(enc)), float(median(cam)))


def camera_stride(frame: float) -> int:
    """Every how many frames a camera of this frame period (s) is read: a camera faster than one frame
    per MIN_INCREMENT every `stride`-th frame (`TrackSet.increment_tracks`; the live rls reads it so)."""
    return max(1, int(MIN_INCREMENT / frame + 0.5)) if frame > 0 else 1


def instrument_lag_of(encoder_period: float, increment_period: float) -> int:
    """`TrackSet.instrument_lag` from the typical encoder period and the typical increment (s)."""
    return max(2, math.ceil(3.0 * encoder_period / increment_period) + 1)


def _runs(t: np.ndarray, max_gap: float, breaks: np.ndarray | None = None) -> list[tuple[int, int]]:
    """[start, stop) index ranges of a time series with no step longer than max_gap and no break."""
    if t.size == 0:
        return []
    cut = np.diff(t) > max_gap
    if breaks is not None:
        cut |= breaks[:-1]
    starts = np.concatenate(([0], np.flatnonzero(cut) + 1))
    stops = np.concatenate((starts[1:], [t.size]))
    return [(int(a), int(b)) for a, b in zip(starts, stops, strict=True) if b - a >= 2]


@dataclass
class _Run:
    """One gap-free encoder stretch of a phase, with the camera samples inside it."""

    phase: str
    enc_t: np.ndarray
    enc_r: np.ndarray
    enc_l: np.ndarray
    cam: Stretch


STATS = (
    "poses",
    "poses_ok",
    "poses_used",
    "encoder_gaps",
    "encoder_glitches",
    "headings_wrapped",
    "heading_flips_corrected",
    "heading_flips_dropped",
    "heading_flip_runs",
    "heading_flips_unconfirmed",
    "undecided_headings_dropped",
    "wild_headings",
    "outlier_poses_dropped",
    "hidden_turns",
    "heading_splits",
    "repeated_times",
)


def build_tracks(
    data: SessionData,
    phases: Sequence[Phase],
    wheels: WheelAngles,
    *,
    max_gap: float = DEFAULT_MAX_GAP,
) -> TrackSet:
    """Tracks of the given phases from the session's ok poses and the given wheel angles.

    First every gap-free stretch is collected, then all are screened together
    (`screening.screen_poses`: flips, wild headings and positions), then each
    stretch's kept samples are unwrapped with the encoders into tracks.
    """
    stats: dict[str, float] = dict.fromkeys(STATS, 0)
    runs, glitches = _collect_runs(data, phases, wheels, stats, max_gap)
    scales = measure_scales([r.cam for r in runs], data.nominal)
    verdicts = screen_poses([r.cam for r in runs], data.nominal)
    warnings: list[str] = []
    tracks: list[Track] = []
    found: dict[str, list[np.ndarray]] = {
        "flips_corrected": [],
        "flips_dropped": [],
        "outliers": [],
        "undecided": [],
    }
    for run, v in zip(runs, verdicts, strict=True):
        _count(run.cam.t, v, stats, found)
        c = run.cam
        idx = np.flatnonzero(v.keep)
        t, raw, pr, pl = c.t[idx], v.theta[idx], c.phi_r[idx], c.phi_l[idx]
        stats["headings_wrapped"] += int(np.count_nonzero(np.abs(np.diff(raw)) > math.pi))
        for piece in _unwrap_headings(t, pr, pl, data.nominal, stats, warnings):
            if piece.sum() < MIN_TRACK_POSES:
                continue
            sel = idx[piece]
            theta = _guided_unwrap(raw[piece], pr[piece], pl[piece], data.nominal)
            tracks.append(
                Track(
                    run.phase,
                    run.enc_t,
                    run.enc_r,
                    run.enc_l,
                    c.t[sel],
                    c.x[sel],
                    c.y[sel],
                    theta,
                    c.phi_r[sel],
                    c.phi_l[sel],
                )
            )
    stats["poses_used"] = sum(len(t) for t in tracks)
    stats["encoder_glitches"] = len(glitches)
    warnings.extend(_screen_warnings(stats))
    if stats["poses"] and stats["poses_ok"] < stats["poses"]:
        lost = stats["poses"] - stats["poses_ok"]
        if lost > 0.2 * stats["poses"]:
            warnings.append(
                f"{lost} of {stats['poses']} camera poses are missing or rejected; check the lighting and "
                "the marker if this is more than a few percent"
            )
    screened = {k: np.concatenate(v) if v else np.empty(0) for k, v in found.items()}
    return TrackSet(
        tracks,
        data.nominal,
        wheels.source,
        warnings,
        stats,
        screened,
        glitches,
        marker=session_marker(data),
        scales=scales,
        tick=wheels.tick,
        pose_source=data.pose_source,
    )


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


def session_marker(data: SessionData) -> MarkerMount:
    """The marker the session's tracker assumed (camera.marker in session.json); for a session
    without one (imported poses of the robot's base), the axle itself."""
    return MarkerMount.from_record((data.manifest.get("camera") or {}).get("marker")) or MarkerMount()


def _collect_runs(
    data: SessionData, phases: Sequence[Phase], wheels: WheelAngles, stats: dict[str, float], max_gap: float
) -> tuple[list[_Run], tuple[Glitch, ...]]:
    """Per phase, the encoder stretches without gaps or glitches and the ok camera samples inside."""
    poses = data.poses
    runs: list[_Run] = []
    glitches: list[Glitch] = []
    usable = _first_at_each_time(poses.t, poses.is_ok, stats)
    tol = boundary_tolerance(data)
    for phase in phases:
        in_phase = (poses.t >= phase.t0 - tol) & (poses.t <= phase.t1 + tol)
        stats["poses"] += int(in_phase.sum())
        ok = in_phase & usable
        stats["poses_ok"] += int(ok.sum())
        w = wheels.window(phase.t0 - tol, phase.t1 + tol)
        glitches.extend(w.glitches)
        stats["encoder_gaps"] += int(np.count_nonzero(np.diff(w.t) > max_gap))
        for a, b in _runs(w.t, max_gap, w.breaks):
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
            runs.append(_Run(phase.name, et, er, el, stretch))
    return runs, tuple(glitches)


def _first_at_each_time(t: np.ndarray, ok: np.ndarray, stats: dict[str, float]) -> np.ndarray:
    """The ok poses, without those stamped at the time of the ok pose before them.

    A repeated time adds no increment, and a zero time step breaks the fits (a tracker that
    stamps frames with a coarse clock does this); the first pose at each time is used.
    """
    usable = ok.copy()
    rows = np.flatnonzero(usable)
    repeats = rows[1:][np.diff(t[rows]) <= 0]
    usable[repeats] = False
    stats["repeated_times"] += int(repeats.size)
    return usable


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


def _screen_warnings(stats: dict[str, float]) -> list[str]:
    """One sentence per kind of camera fault the screen found and repaired, naming it.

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
    wild = int(stats["outlier_poses_dropped"])
    if wild:
        out.append(
            f"{wild} camera pose(s) were far from where the encoders put the robot and were dropped (wild "
            "frames: a reflection, another marker, a tracker that lost the LEDs), not a wiring fault"
        )
    return out


def _nominal_turn(pr: np.ndarray, pl: np.ndarray, nominal: Params) -> np.ndarray:
    return nominal.alpha_right * pr + nominal.alpha_left * pl


def _guided_unwrap(raw: np.ndarray, pr: np.ndarray, pl: np.ndarray, nominal: Params) -> np.ndarray:
    pred = _nominal_turn(pr, pl, nominal)
    q = np.unwrap(wrap_angle(raw - pred))
    return q + pred


def _unwrap_headings(
    t: np.ndarray,
    pr: np.ndarray,
    pl: np.ndarray,
    nominal: Params,
    stats: dict[str, float],
    warnings: list[str],
) -> list[np.ndarray]:
    """Boolean masks of the pieces that can be unwrapped with the encoders; doubtful gaps split."""
    n = t.size
    if n == 0:
        return []
    pred = _nominal_turn(pr, pl, nominal)
    masks: list[np.ndarray] = []
    turn = np.abs(np.diff(pred))
    hidden = turn > math.pi
    doubtful = turn * NOMINAL_TOLERANCE > 0.5 * math.pi
    if hidden.any():
        stats["hidden_turns"] += int(hidden.sum())
        worst = int(np.argmax(turn))
        lost = t[worst + 1] - t[worst]
        warnings.append(
            f"the camera lost the robot for {lost:.1f} s at t = {t[worst]:.1f} s while it turned about "
            f"{math.degrees(turn[worst]):.0f} degrees; the heading was unwrapped with the encoders"
        )
    cuts = np.flatnonzero(doubtful) + 1
    stats["heading_splits"] += int(cuts.size)
    for piece in np.split(np.arange(n), cuts):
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
