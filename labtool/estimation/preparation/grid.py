"""Stage 6 of the preparation: the sampling grid the increment methods read.

paper, four_param and rls regress increments between successive camera
samples, with the regressors of increments `lag` away as instruments. Which
samples make an increment, and how far `lag` is, depends on the camera's and
the encoders' periods only, so it is settled here, once per track set, and kept
in the set's cache; a subset (a cross-validation fold) works it out again from
its own tracks with the same functions.
"""

from __future__ import annotations

import itertools
import math
from typing import TYPE_CHECKING

import numpy as np

from labtool.estimation.stats import median

if TYPE_CHECKING:
    from labtool.estimation.tracks import Track, TrackSet

CAMERA_GAP_FRAMES = 3.0  # a camera step longer than this many typical frames is a gap (`increment_tracks`)
MIN_INCREMENT = 0.05  # s: the increments of paper, four_param and rls span about this at least


def sample(ts: TrackSet) -> TrackSet:
    """The stage: the set's grid, worked out now (kept in its cache) and for its subsets later."""
    ts.grid = sample_tracks
    ts.increment_tracks  # noqa: B018 -- worked out here, once, for every method that reads it
    return ts


def sample_tracks(tracks: list[Track]) -> tuple[list[Track], int]:
    """The increment tracks of `tracks` and their instrument lag (`TrackSet.grid`)."""
    rows = increment_tracks(tracks)
    return rows, instrument_lag(tracks, rows)


def increment_tracks(tracks: list[Track]) -> list[Track]:
    """The tracks cut where the camera lost the robot for more than CAMERA_GAP_FRAMES frames: for the
    methods that regress increments between successive camera samples (paper, four_param, rls).

    An increment across a camera gap spans many frames of motion, so its regressor is many times
    the others', and as the instrument of the rows `lag` away it weighs their noise that many
    times: four 1 s gaps in 100 s took paper's standard deviations from 0.11 % to 1 %. Cut
    there, each side is a stretch of its own (one increment lost per gap); ml, which
    dead-reckons across a gap, keeps the tracks whole. The camera samples are views, and the
    encoder grid is kept whole, as `Track.cut` does.

    A camera faster than 20 Hz is read every few frames, so that an increment spans about
    MIN_INCREMENT: the heading and position noise of each sample is the same at any rate while
    the motion in an increment shrinks with it, and paper's standard deviations at 60 Hz were
    4.6 times those at 20 Hz (of a session three times as rich). Read every third frame, they
    are the 20 Hz ones. At 20 Hz and below every frame is used.
    """
    steps = [np.diff(t.t) for t in tracks if len(t) > 1]
    if not steps:
        return list(tracks)
    frame = float(median(np.concatenate(steps)))
    longest = CAMERA_GAP_FRAMES * frame
    stride = camera_stride(frame)
    out = []
    for t in tracks:
        cuts = np.flatnonzero(np.diff(t.t) > longest) + 1
        bounds = [0, *cuts.tolist(), len(t)]
        out.extend(t.cut(slice(a, b, stride)) for a, b in itertools.pairwise(bounds) if b - a > stride)
    return out


def instrument_lag(tracks: list[Track], rows: list[Track]) -> int:
    """Camera samples between increments that share no encoder reading (see stats.fit_increments).

    Linear interpolation ties a camera sample to the two encoder readings
    around it; three encoder periods of separation leave a margin for jitter.
    Counted in the increments the methods fit: those of `rows`, the `increment_tracks` of `tracks`.
    """
    cam = np.concatenate([np.diff(t.t) for t in rows if len(t) > 1]) if rows else np.empty(0)
    enc = np.concatenate([np.diff(t.enc_t) for t in tracks if t.enc_t.size > 1]) if tracks else []
    if len(cam) == 0 or len(enc) == 0:
        return 2
    return instrument_lag_of(float(median(enc)), float(median(cam)))


def camera_stride(frame: float) -> int:
    """Every how many frames a camera of this frame period (s) is read: a camera faster than one frame
    per MIN_INCREMENT every `stride`-th frame (`increment_tracks`; the live rls reads it so)."""
    return max(1, int(MIN_INCREMENT / frame + 0.5)) if frame > 0 else 1


def instrument_lag_of(encoder_period: float, increment_period: float) -> int:
    """`instrument_lag` from the typical encoder period and the typical increment (s)."""
    return max(2, math.ceil(3.0 * encoder_period / increment_period) + 1)
