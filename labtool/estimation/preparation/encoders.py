"""Stage 1 of the preparation: encoder readings that changed faster than the wheels can turn.

A garbled reply decodes to a count such as 9.2e18, a counter skips thousands
of ticks. A wheel's speed changes smoothly, so an interval whose rate departs
from the running median of its neighbours' by more than three wheel speeds
(local, or the session's median) is a glitch: a single bad reading between two
that agree is dropped, a jump that stays cuts the encoder stream there (never
bridged). Screened once per session, before any wheel angle is computed, so
that every phase (identification, validation, trajectory motions) sees the
same readings. Vectorised and linear in the number of readings.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from labtool.estimation.stats import median

DEFAULT_MAX_GAP = 0.25  # s: readings further apart are a gap, never bridged (`sync.interpolate_counts`)
GLITCH_FACTOR = 3.0  # a rate this many wheel speeds away from its neighbours' median is a glitch
GLITCH_WINDOW = 5  # encoder intervals in that running median
MIN_GLITCH_TICKS = 20.0  # ticks per reading below which a change is never called a glitch
MIN_MOVING_INTERVALS = 20


@dataclass(frozen=True)
class Glitch:
    """One encoder reading that changed faster than the wheels can turn."""

    t: float  # time of the first bad reading
    wheel: str  # "left", "right" or "both"
    ticks: float  # the count change of the bad interval
    kind: str  # "spike": one reading, dropped; "step": a jump that stays, the stream is cut there

    def describe(self) -> str:
        return f"{self.wheel} count {self.ticks:+.3g} ticks at t = {self.t:.2f} s"


@dataclass(frozen=True)
class EncoderScreen:
    keep: np.ndarray  # readings to use
    breaks: np.ndarray  # per kept reading: the interval to the next kept reading must not be bridged
    glitches: tuple[Glitch, ...]
    limit: float  # ticks per second: the median departure from the neighbours' rate called a glitch


def screen_encoders(t: np.ndarray, left: np.ndarray, right: np.ndarray) -> EncoderScreen:
    """Find readings whose counts change faster than the wheels can turn (see the module notes).

    A wheel's speed changes smoothly (it has inertia and a speed loop), so the
    rate of each interval is compared with the running median of its
    neighbours' rates: a glitch departs from it by more than GLITCH_FACTOR times
    the local (or the session's median) wheel speed, plus MIN_GLITCH_TICKS of
    quantisation. Medians, so that even many glitches do not hide one another.
    """
    n = t.size
    no = EncoderScreen(np.ones(n, dtype=bool), np.zeros(n, dtype=bool), (), math.inf)
    if n < 3:
        return no
    counts = np.column_stack([np.asarray(left, dtype=float), np.asarray(right, dtype=float)])
    dt = np.maximum(np.diff(t), 1e-3)
    d = np.diff(counts, axis=0)
    rate = d / dt[:, None]
    moving = np.abs(d) > 2.0
    typical = float(median(np.abs(rate[moving]))) if moving.sum() >= MIN_MOVING_INTERVALS else 0.0
    floor = MIN_GLITCH_TICKS / float(median(dt))
    # |rate - local| > 3 max(|local|, typical) + floor needs |rate| > 2 typical + floor: only such
    # intervals (and their neighbours, for the spike test) need the running median.
    local = np.zeros_like(rate)
    fast = (np.abs(rate) > 2.0 * typical + floor).any(axis=1)
    around = fast.copy()  # the fast intervals and their neighbours (a mask: sorting their indices is slow)
    around[1:] |= fast[:-1]
    around[:-1] |= fast[1:]
    near = np.flatnonzero(around)
    if near.size:
        half = GLITCH_WINDOW // 2
        padded = np.concatenate([np.repeat(rate[:1], half, axis=0), rate, np.repeat(rate[-1:], half, axis=0)])
        windows = np.stack([padded[near + k] for k in range(GLITCH_WINDOW)], axis=1)
        local[near] = median(windows, axis=1)
    limit = GLITCH_FACTOR * np.maximum(np.abs(local), typical) + floor
    bad_wheel = np.abs(rate - local) > limit
    bad_wheel[~around] = False
    bad = bad_wheel.any(axis=1)
    if not bad.any():
        return EncoderScreen(no.keep, no.breaks, (), float(median(limit)))
    keep = np.ones(n, dtype=bool)
    step = np.zeros(n - 1, dtype=bool)
    glitches: list[Glitch] = []
    i = 0
    while i < n - 1:
        if not bad[i]:
            i += 1
            continue
        wheel = _wheel(bad_wheel[i])
        # A single bad reading k = i + 1 between two that agree: drop it.
        if i + 1 < n - 1 and bad[i + 1]:
            span = max(t[i + 2] - t[i], 1e-3)
            merged = (counts[i + 2] - counts[i]) / span
            if np.all(np.abs(merged - local[i]) <= limit[i]):
                keep[i + 1] = False
                glitches.append(Glitch(float(t[i + 1]), wheel, float(_worst(d[i])), "spike"))
                i += 2
                continue
        step[i] = True
        glitches.append(Glitch(float(t[i + 1]), wheel, float(_worst(d[i])), "step"))
        i += 1
    # A step between kept readings j and the next kept one breaks the interval after j.
    index = np.flatnonzero(keep)
    steps_before = np.concatenate(([0], np.cumsum(step)))  # steps in intervals < k
    breaks = np.zeros(index.size, dtype=bool)
    breaks[:-1] = steps_before[index[1:]] > steps_before[index[:-1]]
    full = np.zeros(n, dtype=bool)
    full[index] = breaks
    return EncoderScreen(keep, full[keep], tuple(glitches), float(median(limit)))


def _wheel(which: np.ndarray) -> str:
    return "both" if which.all() else ("left" if which[0] else "right")


def _worst(d: np.ndarray) -> float:
    return float(d[int(np.argmax(np.abs(d)))])
