"""The preparation as one pass: a session's raw rows in, the tracks every method fits out.

The stages, in order, each visited once for the whole session:

1. encoders screened (`encoders`): glitches dropped or the stream cut there;
2. wheel angles (`wheels`): from the counts kept, and from the wheel speeds where recorded;
3. tracks cut at gaps (`stretches`): each phase cut where the encoder stream has a gap, the ok
   camera samples inside, with the wheel angles at their times;
4. poses screened (`poses`): the recorder's faults, the camera's scales, heading flips and wild frames;
5. headings unwrapped (`headings`): with the encoders, into tracks;
6. grid (`grid`): the increments and instrument lag the increment methods read.

A session holds up to three groups of tracks: the dense phases (identification) from the counts,
the same phases from the wheel speeds, and the validation phase. Each stage works on every group
before the next stage starts; within a stage each group is judged on its own (the screen's noise
levels are a group's), so a validation phase is screened as it would be alone.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

from labtool.estimation.preparation import grid
from labtool.estimation.preparation.encoders import DEFAULT_MAX_GAP, EncoderScreen, Glitch, screen_encoders
from labtool.estimation.preparation.headings import unwrap_runs
from labtool.estimation.preparation.poses import ScreenedPoses, screen_runs, screen_warnings
from labtool.estimation.preparation.stretches import Run, boundary_tolerance, cut_at_gaps, lost_warning
from labtool.estimation.preparation.wheels import (
    WheelAngles,
    angles_from_counts,
    angles_from_speeds,
    has_speeds,
)
from labtool.estimation.tracks import Track, TrackSet
from labtool.kinematics.marker import MarkerMount
from labtool.session.data import Phase, SessionData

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
    "repeated_poses",
    "frozen_stretches",
    "frozen_poses",
    "frozen_seconds",
)


@dataclass
class Prepared:
    """What the preparation made of a session: the screened wheel angles and the groups of tracks."""

    encoders: EncoderScreen
    wheels: WheelAngles  # from the counts, glitches left out: endpoints and umbmark read them too
    dense: list[Phase]  # the phases the dense methods fit (`estimation_phases`)
    counts: TrackSet | None = None  # the dense phases from the counts (None: no moving wheels there)
    speeds: TrackSet | None = None  # the same phases from the wheel speeds, where recorded
    validation: TrackSet | None = None  # the validation phase, when asked for


@dataclass
class _Group:
    """One set of tracks on its way through the stages."""

    name: str
    phases: Sequence[Phase]
    wheels: WheelAngles
    stats: dict[str, float] = field(default_factory=lambda: dict.fromkeys(STATS, 0))
    runs: list[Run] = field(default_factory=list)
    glitches: tuple[Glitch, ...] = ()
    screened: ScreenedPoses | None = None
    tracks: list[Track] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


def estimation_phases(data: SessionData) -> list[Phase]:
    """Phases for the dense methods: those named identification, else all but validation and trajectory."""
    named = [p for p in data.phases if p.name == "identification"]
    if named:
        return named
    return [p for p in data.phases if p.name != "validation" and not p.is_trajectory]


def prepare(
    data: SessionData,
    *,
    dense: bool = True,
    validation: Phase | None = None,
    max_gap: float = DEFAULT_MAX_GAP,
) -> Prepared:
    """The session through the six stages (see the module notes): the dense phases' tracks (unless
    `dense` is false) and the tracks of the phase `validation`, if given."""
    screen = screen_encoders(data.encoders.t, data.encoders.left, data.encoders.right)  # 1
    wheels = angles_from_counts(data.encoders, data.ticks_per_rev, screen, data.wheel_noise)  # 2
    phases = estimation_phases(data) if dense else []
    groups: list[_Group] = []
    if phases and any(wheels.window(p.t0, p.t1).moves for p in phases):
        groups.append(_Group("counts", phases, wheels))
    if phases and has_speeds(data.encoders):
        groups.append(_Group("speeds", phases, angles_from_speeds(data.encoders, data.ticks_per_rev)))
    if validation is not None:
        groups.append(_Group("validation", [validation], wheels))
    sets = _tracks(data, groups, max_gap)  # 3-6
    out = Prepared(screen, wheels, phases)
    counts = sets.get("counts")
    # Poses the screen had to drop (front and back undecidable) are poses too few, not no poses.
    if counts is not None and (counts.tracks or counts.stats["undecided_headings_dropped"]):
        out.counts = counts
    speeds = sets.get("speeds")
    if speeds is not None and speeds.tracks:
        out.speeds = speeds
    out.validation = sets.get("validation")
    return out


def prepare_tracks(
    data: SessionData, phases: Sequence[Phase], wheels: WheelAngles, *, max_gap: float = DEFAULT_MAX_GAP
) -> TrackSet:
    """Stages 3-6 for the given phases and wheel angles alone (tests, benchmarks, other wheel angles)."""
    return _tracks(data, [_Group("tracks", phases, wheels)], max_gap)["tracks"]


def _tracks(data: SessionData, groups: list[_Group], max_gap: float) -> dict[str, TrackSet]:
    """Stages 3 to 6, each on every group before the next."""
    if not groups:
        return {}
    tol = boundary_tolerance(data)
    for g in groups:  # 3: cut at gaps
        g.runs, g.glitches = cut_at_gaps(data, g.phases, g.wheels, g.stats, max_gap=max_gap, tol=tol)
    for g in groups:  # 4: poses screened
        g.screened = screen_runs(g.runs, data.nominal, g.stats)
    for g in groups:  # 5: headings unwrapped, into tracks
        assert g.screened is not None
        g.tracks, g.warnings = unwrap_runs(g.screened, data.nominal, g.stats)
    marker = session_marker(data)
    out: dict[str, TrackSet] = {}
    for g in groups:
        assert g.screened is not None
        g.stats["poses_used"] = sum(len(t) for t in g.tracks)
        g.stats["encoder_glitches"] = len(g.glitches)
        ts = TrackSet(
            g.tracks,
            data.nominal,
            g.wheels.source,
            g.warnings + screen_warnings(g.stats) + lost_warning(g.stats),
            g.stats,
            g.screened.found,
            g.glitches,
            marker=marker,
            scales=g.screened.scales,
            tick=g.wheels.tick,
            wheel_noise=g.wheels.noise,
            pose_source=data.pose_source,
        )
        out[g.name] = grid.sample(ts) if g.name != "validation" else ts  # 6: validation only dead-reckons
    return out


def session_marker(data: SessionData) -> MarkerMount:
    """The marker the session's tracker assumed (camera.marker in session.json); for a session
    without one (imported poses of the robot's base), the axle itself."""
    return MarkerMount.from_record((data.manifest.get("camera") or {}).get("marker")) or MarkerMount()


__all__ = ["Prepared", "estimation_phases", "prepare", "prepare_tracks"]
