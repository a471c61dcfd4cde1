"""Tracks: synchronised stretches of encoder and camera data, the input of every trajectory estimator.

A *track* is a stretch of one phase in which the encoder stream has no gap and
the camera headings can be unwrapped without doubt, its poses screened. The
preparation (`labtool.estimation.preparation`) makes them from a session's raw
rows in one pass; estimators never see raw rows. A `TrackSet` is the tracks of
some phases with what was dropped on the way and why: counted in
`TrackSet.stats`, its times kept in `TrackSet.screened`.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from labtool.estimation.stats import wrap_angle
from labtool.estimation.units import Scales
from labtool.kinematics.marker import MarkerMount
from labtool.kinematics.params import Params
from labtool.session.pose_source import PoseSource
from labtool.session.wheel_noise import WheelNoise

if TYPE_CHECKING:
    from labtool.estimation.preparation.encoders import Glitch

MIN_TRACK_POSES = 5

__all__ = ["wrap_angle"]  # re-exported: callers take it from here with the tracks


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
    # "undecided" (short segments whose front and back nothing could tell), "frozen" (where a frozen
    # pose stream began: `preparation.recorder`); and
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
    # What the wheel angles carry besides the truth: the counts' rounding (in counts of `tick`) and an
    # import's integration walk (`WheelAngles.noise`), for `labtool.estimation.quantisation`.
    wheel_noise: WheelNoise = field(default_factory=WheelNoise)
    # The preparation's grid stage (`preparation.grid.sample_tracks`): the increment tracks and the
    # instrument lag of a list of tracks. Given by the preparation, kept by a subset, which works its
    # own out with it when asked.
    grid: Sampler | None = field(default=None, repr=False, compare=False)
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
            wheel_noise=self.wheel_noise,
            grid=self.grid,
            pose_source=self.pose_source,
        )

    @property
    def increment_tracks(self) -> list[Track]:
        """The tracks cut at camera gaps and read every few frames of a fast camera: the increments that
        paper, four_param and rls regress (`preparation.grid.increment_tracks`). Kept in `cache`."""
        return self._sampled()[0]

    @property
    def instrument_lag(self) -> int:
        """Camera samples between increments that share no encoder reading (`preparation.grid`). Kept
        in `cache`: paper, four_param and rls each ask, on every cross-validation fold too."""
        return self._sampled()[1]

    def _sampled(self) -> tuple[list[Track], int]:
        if "grid" not in self.cache:
            if self.grid is None:
                raise ValueError("tracks not made by labtool.estimation.preparation have no grid")
            self.cache["grid"] = self.grid(self.tracks)
        return self.cache["grid"]  # type: ignore[return-value]


# The grid stage's function (`preparation.grid.sample_tracks`): a list of tracks' increment tracks and lag.
Sampler = Callable[[list[Track]], tuple[list[Track], int]]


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
