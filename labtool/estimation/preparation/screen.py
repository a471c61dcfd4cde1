"""The pose screen of stage 4: heading flips and wild frames, each found by what it is.

A real tracker spoils a recording in two ways that must be found by what they
are, not by the damage they do downstream (a wrong estimate, a wiring
sentence, a camera gap that "turned 2.8e17 degrees"):

- **Heading flips.** A tracker that confuses the marker's front and back LEDs
  reports the heading pi off, for one frame or a whole stretch. Each heading
  is judged against the turning the encoders predict *modulo pi*: the
  difference (camera heading minus nominal turning) is doubled before it is
  unwrapped, so a flip, which adds pi, adds 2 pi and vanishes; its running
  median is the slowly varying offset of the true heading, and each frame's
  wrapped residual from it is then near 0 (right), near pi (flipped) or
  neither (a wild heading). A flip of any length at any position is found
  the same way. Which of the two is "right" is decided per segment (a
  stretch with no long camera gap) by the positions: the robot moves forward
  along its heading when the encoders say it drives forward. A segment too
  short (or too still) for that takes the branch of a neighbouring segment
  across the camera gap, when the encoders say the heading cannot have
  turned by anything near pi/2 more than predicted while the camera was
  blind; a long one is otherwise left to what most of its frames say, and a
  short one is dropped, since a tracker that has just found the LEDs again
  often takes the front for the back and a few frames can be flipped whole.
  A flipped frame whose position agrees with the motion is corrected (pi
  added); otherwise it is dropped.
- **Wild positions.** A reflection, another robot's marker or a tracker that
  lost the LEDs puts a pose centimetres or metres off. The camera positions
  are compared with the encoder-predicted motion (nominal path length along
  the smoothed camera heading, its scale fitted). A pose more than 5 robust
  standard deviations (and 3 mm) off the running median of their difference
  is dropped only if it also jumps out of and back onto the track its
  neighbours make, in that difference and in the pose stream itself
  (`breaks_track`): the difference is a random walk (slip), which on a robot
  that slips a lot, or under a very precise pose source, drifts fast; a step
  of the walk moves the track and stays, a wild frame comes back. Wild
  headings are confirmed the same way.

Everything is vectorised and linear in the number of samples.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from labtool.estimation.preparation.stretches import Stretch
from labtool.estimation.stats import mad_sigma, median, moving_median, wrap_angle
from labtool.kinematics.params import Params

HEADING_WINDOW = 9  # camera samples in the running median of the heading offset
POSITION_WINDOW = 21  # camera samples in the running median of the position offset
HEADING_Z = 6.0  # a heading further than this many robust std from 0 and from pi is wild
POSITION_Z = 5.0  # a position further than this many robust std (per axis) off the motion is wild
MIN_HEADING_TOL = 0.03  # rad: the heading tolerance on noise-free data
MIN_POSITION_TOL = 0.003  # m: the position tolerance on noise-free data
MAX_SEGMENT_GAP = 1.0  # s: a camera gap this long starts a new segment of the screen
NOMINAL_TOLERANCE = 0.1  # the nominal parameters are assumed within this fraction of the truth
MIN_VOTING_FRAMES = 60  # a segment this long, oriented by nothing else, is oriented by most of its frames
MAX_CARRY_DOUBT = 0.25 * math.pi  # rad: the most a heading offset may be unknown by to be carried over a gap
TRACK_Z = 3.5  # an increment this many local robust std beyond the local drift is a jump
TRACK_WINDOW = 61  # camera samples over which that local std is measured
MAX_WILD_RUN = POSITION_WINDOW // 2  # samples: the longest run of wild frames a running median finds


@dataclass
class PoseScreen:
    """The verdict on each camera sample of one gap-free stretch."""

    theta: np.ndarray  # headings as recorded, pi added to the flipped ones
    keep: np.ndarray
    flipped: np.ndarray  # headings pi off (corrected where kept)
    wild_heading: np.ndarray  # headings neither right nor pi off
    wild_position: np.ndarray  # positions off the encoder-predicted motion
    undecided: np.ndarray  # samples of short segments whose front and back nothing could tell: dropped
    unconfirmed: np.ndarray  # flipped, on a branch only the majority of its segment's frames chose

    @property
    def corrected(self) -> np.ndarray:
        return self.flipped & self.keep

    @property
    def flips_dropped(self) -> np.ndarray:
        return self.flipped & ~self.keep

    @property
    def outliers(self) -> np.ndarray:
        return ~self.flipped & (self.wild_heading | self.wild_position)

    @property
    def undecided_dropped(self) -> np.ndarray:
        return self.undecided & ~self.wild_heading


@dataclass
class _Segment:
    """Samples [a, b) of one stretch with no long camera gap: heading offset and motion."""

    stretch: int
    a: int
    b: int
    heading: np.ndarray  # smoothed heading: turning plus a slowly varying offset (mod pi, then a branch)
    r: np.ndarray  # each camera heading minus it, wrapped: near 0 right, near pi flipped
    pred: np.ndarray  # the turning the nominal parameters predict
    offset: np.ndarray  # camera heading minus that turning, doubled, unwrapped and halved: flips vanish
    scale: float = 1.0  # camera displacement over nominal odometric displacement
    scale_se: float = math.inf
    # What chose the branch: "position", "carried" (from a neighbour), "majority" (most of its frames)
    # or nothing ("undecided": dropped).
    how: str = "majority"


def screen_poses(stretches: list[Stretch], nominal: Params) -> list[PoseScreen]:
    """Heading flips, wild headings and wild positions of every stretch (see the module notes).

    Screened together because two decisions need the whole session: the noise
    levels the tolerances are set from, and whether a stretch whose heading
    points against its motion is flipped (most stretches agree) or the marker
    is mounted backwards (they all do, which the wiring check reports).
    """
    segments: list[_Segment] = []
    for k, s in enumerate(stretches):
        pred = nominal.alpha_right * s.phi_r + nominal.alpha_left * s.phi_l
        for a, b in _segment_bounds(s.t, pred):
            raw = s.theta[a:b] - pred[a:b]
            doubled = np.unwrap(2.0 * wrap_angle(raw)) * 0.5
            # As for positions (`_verdicts`): on a long segment an end frame is judged against its
            # neighbours, not against itself repeated; the heading offset varies slowly, so mirrored
            # (an extrapolated trend of 1.5 degree noise made false drops at the end of a phase).
            edges = "mirror" if b - a >= 2 * POSITION_WINDOW else "nearest"
            heading = pred[a:b] + moving_median(doubled, min(HEADING_WINDOW, b - a), edges=edges)
            r = wrap_angle(s.theta[a:b] - heading)
            segments.append(_Segment(k, a, b, heading, r, pred[a:b], doubled))
    if not segments:
        return []
    folded = np.concatenate([wrap_angle(2.0 * g.r) * 0.5 for g in segments])
    tol_theta = float(np.clip(HEADING_Z * mad_sigma(folded), MIN_HEADING_TOL, 0.25 * math.pi))
    for g in segments:
        flipped = np.abs(wrap_angle(g.r - math.pi)) <= tol_theta
        right = np.abs(g.r) <= tol_theta
        if flipped.sum() > right.sum():
            _turn(g)
        _motion(g, stretches[g.stretch], nominal)
    _orient(segments)
    _carry(segments, stretches, nominal, tol_theta)
    return _verdicts(stretches, segments, nominal, tol_theta)


def _turn(g: _Segment) -> None:
    """Put a segment's heading offset on the other branch (pi further)."""
    g.heading = g.heading + math.pi
    g.r = wrap_angle(g.r - math.pi)
    g.scale = -g.scale


def _segment_bounds(t: np.ndarray, pred: np.ndarray) -> list[tuple[int, int]]:
    """Cut where the camera was blind long enough, or while the robot turned too much, to unwrap mod pi."""
    cut = (np.diff(t) > MAX_SEGMENT_GAP) | (np.abs(np.diff(pred)) * NOMINAL_TOLERANCE > 0.25 * math.pi)
    edges = np.concatenate(([0], np.flatnonzero(cut) + 1, [t.size]))
    return [(int(a), int(b)) for a, b in itertools.pairwise(edges) if b > a]


def _increments(g: _Segment, s: Stretch, nominal: Params) -> np.ndarray:
    """Nominal odometric displacement between successive samples, along the smoothed camera heading."""
    a, b = g.a, g.b
    ds = 0.5 * (nominal.r_right * np.diff(s.phi_r[a:b]) + nominal.r_left * np.diff(s.phi_l[a:b]))
    dth = np.diff(g.heading)
    mid = g.heading[:-1] + 0.5 * dth
    half = 0.5 * dth
    chord = ds * np.where(np.abs(half) < 1e-6, 1.0, np.sin(half) / np.where(half == 0, 1.0, half))
    return np.column_stack([chord * np.cos(mid), chord * np.sin(mid)])


def _motion(g: _Segment, s: Stretch, nominal: Params) -> None:
    """Scale (and sign) of the camera displacement against the odometric one, with its standard error."""
    if g.b - g.a < 5:
        return
    inc = _increments(g, s, nominal)
    dp = np.column_stack([np.diff(s.x[g.a : g.b]), np.diff(s.y[g.a : g.b])])
    norm2 = np.sum(inc * inc, axis=1)
    if not np.any(norm2 > 0):
        return
    sel = norm2 >= median(norm2[norm2 > 0])
    if sel.sum() < 10:
        return
    ratio = np.sum(dp[sel] * inc[sel], axis=1) / norm2[sel]
    g.scale = float(median(ratio))
    g.scale_se = 1.25 * mad_sigma(ratio - g.scale) / math.sqrt(sel.sum())


def _orient(segments: list[_Segment]) -> None:
    """Segments whose heading points against their motion are turned, unless most of the session's do.

    When most frames point against the motion the marker is mounted back to
    front (or the encoders count backwards): the wiring check says so, nothing
    is corrected here.
    """
    sure = [g for g in segments if abs(g.scale) > 5.0 * g.scale_se]
    for g in sure:
        g.how = "position"
    against = sum(g.b - g.a for g in sure if g.scale < 0)
    if 2 * against > sum(g.b - g.a for g in sure):
        return
    for g in sure:
        if g.scale < 0:
            _turn(g)


def _carry(segments: list[_Segment], stretches: list[Stretch], nominal: Params, tol: float) -> None:
    """Orient the segments the positions could not from their neighbours; drop the short ones left.

    A segment too short for a position check (a few frames between two camera
    gaps, which a tracker that has just found the LEDs again often reports
    flipped whole) has no majority worth the name. Its neighbours across the
    gaps do know their branch, and the encoders ran on while the camera was
    blind, so the heading offset can be carried over where they say it cannot
    have changed by anything near pi/2. The positions' segments are carried
    from first; long segments that nothing else oriented keep their majority,
    and orient their short neighbours in turn.
    """
    ends = [_end_offsets(g) for g in segments]
    _carry_round(segments, stretches, nominal, tol, ends, {"position"})
    for g in segments:
        if g.how == "majority" and g.b - g.a >= MIN_VOTING_FRAMES:
            g.how = "voted"
    _carry_round(segments, stretches, nominal, tol, ends, {"position", "carried", "voted"})
    for g in segments:
        if g.how == "voted":
            g.how = "majority"
        elif g.how == "majority":
            g.how = "undecided"


def _end_offsets(g: _Segment) -> tuple[float, float]:
    """The heading offset (camera minus nominal turning, on the segment's branch) at its two ends.

    Medians of each frame's offset folded onto the branch, over the first and
    the last HEADING_WINDOW frames: flips and a wild frame do not move them.
    """
    e = (g.heading - g.pred) + 0.5 * wrap_angle(2.0 * g.r)
    k = min(HEADING_WINDOW, e.size)
    return float(median(e[:k])), float(median(e[-k:]))


def _carry_round(
    segments: list[_Segment],
    stretches: list[Stretch],
    nominal: Params,
    tol: float,
    ends: list[tuple[float, float]],
    anchors: set[str],
) -> None:
    """One pass each way along the segments: each not yet oriented takes its neighbours' branch.

    Turning a segment moves its offsets by pi, so the verdicts are kept as
    "turn or not" and applied once both sides are known; when the two sides
    disagree, neither is trusted.
    """
    n = len(segments)
    free = [g.how not in anchors for g in segments]
    left: list[bool | None] = [None] * n
    right: list[bool | None] = [None] * n
    for i in range(1, n):
        h, g = segments[i - 1], segments[i]
        if free[i] and (not free[i - 1] or left[i - 1] is not None) and _adjacent(h, g):
            base = ends[i - 1][1] + (math.pi if left[i - 1] else 0.0)
            left[i] = _branch(ends[i][0] - base, _doubt(h, g, stretches[g.stretch], nominal, tol))
    for i in range(n - 2, -1, -1):
        g, h = segments[i], segments[i + 1]
        if free[i] and (not free[i + 1] or right[i + 1] is not None) and _adjacent(g, h):
            base = ends[i + 1][0] + (math.pi if right[i + 1] else 0.0)
            right[i] = _branch(ends[i][1] - base, _doubt(g, h, stretches[g.stretch], nominal, tol))
    for i, g in enumerate(segments):
        votes = {v for v in (left[i], right[i]) if v is not None}
        if not free[i] or len(votes) != 1:
            continue
        if votes.pop():
            _turn(g)
            ends[i] = (ends[i][0] + math.pi, ends[i][1] + math.pi)
        g.how = "carried"


def _adjacent(h: _Segment, g: _Segment) -> bool:
    """Successive segments of one stretch: the encoders ran on between them."""
    return h.stretch == g.stretch and h.b == g.a


def _doubt(h: _Segment, g: _Segment, s: Stretch, nominal: Params, tol: float) -> float:
    """How far the heading offset may have moved from the end of h to the start of g (rad).

    The turning the nominal parameters predict is off by at most
    NOMINAL_TOLERANCE of each wheel's own contribution (a straight run turns
    the robot too when the radii differ), between the middles of the two
    end windows; the heading noise of the two medians is within `tol`.
    """
    i = max(h.b - 1 - HEADING_WINDOW // 2, h.a)
    j = min(g.a + HEADING_WINDOW // 2, g.b - 1)
    turns = abs(nominal.alpha_right * (s.phi_r[j] - s.phi_r[i])) + abs(
        nominal.alpha_left * (s.phi_l[j] - s.phi_l[i])
    )
    return NOMINAL_TOLERANCE * float(turns) + tol


def _branch(d: float, doubt: float) -> bool | None:
    """Turn (True), keep (False) or cannot tell (None), from the offset step d across a gap.

    Only where the doubt is well under pi/2 can a step near 0 and one near pi
    not be mistaken for each other; a step near neither breaks what the
    doubt assumes (a wild end, slip), so nothing is carried.
    """
    d = abs(float(wrap_angle(d)))
    if doubt > MAX_CARRY_DOUBT:
        return None
    if d <= doubt:
        return False
    if d >= math.pi - doubt:
        return True
    return None


def _moving_quartile(x: np.ndarray, size: int) -> np.ndarray:
    """Centred running lower quartile of odd `size` (the end values repeated beyond the ends)."""
    half = size // 2
    padded = np.concatenate((np.full(half, x[0]), x, np.full(half, x[-1])))
    windows = np.lib.stride_tricks.sliding_window_view(padded, size)
    return np.partition(windows, size // 4, axis=1)[:, size // 4]


def _spans(starts: np.ndarray, length: int, size: int) -> np.ndarray:
    """The indices in [0, size) that the spans [s, s + length) cover, s sorted: sorted, each once."""
    lo = np.clip(starts, 0, size)
    hi = np.clip(starts + length, 0, size)
    first = np.flatnonzero(np.concatenate(([True], lo[1:] > hi[:-1])))  # where overlapping spans start
    lo, hi = lo[first], hi[np.append(first[1:] - 1, hi.size - 1)]  # the spans' ends are sorted too
    lengths = hi - lo
    return np.repeat(lo - np.cumsum(lengths) + lengths, lengths) + np.arange(lengths.sum())


def breaks_track(t: np.ndarray, e: np.ndarray, at: np.ndarray | None = None) -> np.ndarray:
    """Per sample of e (n x k: the poses, their difference from odometry, or a heading offset): does it
    jump away from the track its neighbours make and come back?

    That difference is a random walk (slip) plus noise, and a random walk may drift fast where the
    wheels slip much: its level is no test of a frame, its local increments are. A step of the walk
    moves the track and stays; a wild frame jumps out and back. So a sample breaks the track when its
    increment in (from the previous sample) and its increment out (to the next), each less the local
    drift, point opposite ways and both exceed TRACK_Z local robust standard deviations of the
    increments, measured over the TRACK_WINDOW samples around (a turn whose slip varies fast sets its
    own scale); an end sample, when it is that far off the line through its next two. Or it lies in
    a short run (at most MAX_WILD_RUN samples) cut off by two such jumps that undo each other (a
    reflection seen for a few frames, whose frames sit on a track of their own).

    Only the samples of the mask `at` (all if None) are judged; the others are False. The callers
    ask about the few that a cheaper test has found, and a sample's verdict depends only on the
    jumps of the increments within MAX_WILD_RUN of it, theirs on the scale over the TRACK_WINDOW
    increments around, and those on the drift of the 11 around: only these are computed (over an
    hour at 120 Hz the whole segment cost 0.2-0.4 s a call), with the same numbers as over all.
    """
    n = e.shape[0]
    at = np.ones(n, dtype=bool) if at is None else np.asarray(at, dtype=bool)
    if n < 5:
        return at.copy()
    asked = np.flatnonzero(at)
    if asked.size == 0:
        return at.copy()
    e = e.reshape(n, -1)
    k = e.shape[1]
    # The lower quartile of |k normal components|, in standard deviations: a quartile, not the median,
    # so that a session with a quarter of its frames thrown (half its increments) still has a scale.
    q = 0.3186 if k == 1 else 0.7585
    size = min(TRACK_WINDOW, (n - 1) | 1)
    half = size // 2
    w = min(11, size)  # the running median of the increments: the local drift
    # The increments (j: from sample j to j + 1) whose jumps are needed, and those whose sizes scale them.
    need = _spans(asked - MAX_WILD_RUN, 2 * MAX_WILD_RUN, n - 1)
    scaled = _spans(need - half, size, n - 1)
    dense = 3 * scaled.size > n  # a third of the segment or more: all of it, without the gathers
    if dense:
        need = scaled = np.arange(n - 1)
        d = np.diff(e, axis=0)
        drift = np.column_stack([moving_median(d[:, j], w) for j in range(k)])
    else:
        d = e[scaled + 1] - e[scaled]
        rows = np.clip(scaled[:, None] + np.arange(-(w // 2), w // 2 + 1), 0, n - 2)  # the end ones repeated
        windows = e[rows + 1] - e[rows]
        windows.sort(axis=1)
        drift = windows[:, w // 2]
    d = d - drift
    size_d = np.sqrt(np.sum(d * d, axis=1))
    if dense:
        limit = TRACK_Z * _moving_quartile(size_d, size) / q  # per increment
    else:
        rows = np.searchsorted(scaled, np.clip(need[:, None] + np.arange(-half, half + 1), 0, n - 2))
        limit = TRACK_Z * np.partition(size_d[rows], size // 4, axis=1)[:, size // 4] / q

    def in_d(j: np.ndarray | int) -> np.ndarray:  # increment j's row of d and size_d
        return np.asarray(j) if dense else np.searchsorted(scaled, j)

    def in_limit(j: np.ndarray | int) -> np.ndarray:  # increment j's row of limit
        return np.asarray(j) if dense else np.searchsorted(need, j)

    big = size_d[in_d(need)] > limit
    off = np.zeros(n, dtype=bool)
    i = asked[(asked > 0) & (asked < n - 1)]
    jin, jout = in_d(i - 1), in_d(i)
    off[i] = big[in_limit(i - 1)] & big[in_limit(i)] & (np.sum(d[jin] * d[jout], axis=1) < 0)
    # The ends: off the line through the next two samples (whose noise is about twice an increment's).
    for i, j, m in ((0, 1, 2), (n - 1, n - 2, n - 3)):
        if at[i]:
            f = (t[j] - t[i]) / (t[m] - t[j]) if t[m] != t[j] else 1.0
            miss = e[i] - (e[j] + f * (e[j] - e[m]))
            off[i] = float(np.sqrt(np.sum(miss * miss))) > 2.0 * limit[in_limit(min(i, n - 2))]
    # Short runs between two jumps that undo each other (or one jump and an end of the segment): a
    # sample's run lies between the last jump before it, a, and the first at or after it, b.
    cut = need[big]
    pos = np.searchsorted(cut, asked)
    a = np.concatenate(([-1], cut))[pos]
    b = np.concatenate((cut, [n - 1]))[pos]
    run = (b - a <= MAX_WILD_RUN) & (b - a != n)
    short = np.zeros(n, dtype=bool)
    for a_, b_ in sorted(set(zip(a[run].tolist(), b[run].tolist(), strict=True))):
        lo, hi = a_ + 1, b_ + 1  # samples lo..hi-1 lie between the jumps a_ and b_ (increments)
        if a_ >= 0 and b_ < n - 1:
            ja, jb = in_d(a_), in_d(b_)
            jin, jout = d[ja], d[jb]
            if not (np.dot(jin, jout) < 0 and np.linalg.norm(jin + jout) < 0.5 * min(size_d[ja], size_d[jb])):
                continue
        short[lo:hi] = True
    return (off | short) & at


def _verdicts(
    stretches: list[Stretch], segments: list[_Segment], nominal: Params, tol_theta: float
) -> list[PoseScreen]:
    """Per sample: flipped, wild heading, wild position, undecided; then what is kept."""
    out = [
        PoseScreen(
            s.theta.copy(),
            *(np.zeros(s.t.size, dtype=bool) for _ in range(6)),
        )
        for s in stretches
    ]
    offsets: list[tuple[_Segment, np.ndarray, np.ndarray]] = []  # (segment, off its running median, diff)
    for g in segments:
        s, v = stretches[g.stretch], out[g.stretch]
        t = s.t[g.a : g.b]
        near_pi = np.abs(wrap_angle(g.r - math.pi)) <= tol_theta
        right = np.abs(g.r) <= tol_theta
        # Off the heading offset's running median, and off the track of its neighbours' offsets too (a slip
        # that turns the robot less than the wheels say, fast, moves the offset but stays on that track).
        own = np.unwrap(2.0 * wrap_angle(s.theta[g.a : g.b])) * 0.5  # the heading stream itself, mod pi
        wild = ~near_pi & ~right  # the track is asked about only where this found a candidate
        wild = breaks_track(t, g.offset[:, None], wild)
        wild = breaks_track(t, own[:, None], wild)
        v.wild_heading[g.a : g.b] = wild
        if g.how == "undecided":  # dropped; its motion, along a heading of unknown branch, is not checked
            v.undecided[g.a : g.b] = True
            continue
        # A heading kept that is near neither branch (slip moved its offset): the nearer one.
        nearer_pi = ~near_pi & ~right & ~wild & (np.abs(wrap_angle(g.r - math.pi)) < np.abs(g.r))
        v.flipped[g.a : g.b] = near_pi | nearer_pi
        v.unconfirmed[g.a : g.b] = (near_pi | nearer_pi) & (g.how == "majority")
        if g.b - g.a < 5:
            continue
        inc = _increments(g, s, nominal) * g.scale
        odo = np.vstack([np.zeros((1, 2)), np.cumsum(inc, axis=0)])
        diff = np.column_stack([s.x[g.a : g.b], s.y[g.a : g.b]]) - odo
        w = min(POSITION_WINDOW, g.b - g.a)
        # On a segment long enough to show it, the edges continue the neighbours' trend: an end pose is
        # judged against them, not against itself repeated. (A glimpse of a few frames between two
        # gaps keeps the plain edges: two neighbours are too few to extrapolate its trend.)
        edges = "trend" if g.b - g.a >= 2 * POSITION_WINDOW else "nearest"
        local = np.column_stack([moving_median(diff[:, k], w, edges=edges) for k in (0, 1)])
        offsets.append((g, diff - local, diff))
    if offsets:
        sigma = mad_sigma(np.concatenate([e.ravel() for _, e, _ in offsets]))
        tol_xy = max(POSITION_Z * sigma, MIN_POSITION_TOL)
        for g, e, diff in offsets:
            s, t = stretches[g.stretch], stretches[g.stretch].t[g.a : g.b]
            wild = np.hypot(e[:, 0], e[:, 1]) > tol_xy  # the track: asked only where this found a candidate
            wild = breaks_track(t, diff, wild)
            wild = breaks_track(t, np.column_stack([s.x[g.a : g.b], s.y[g.a : g.b]]), wild)
            out[g.stretch].wild_position[g.a : g.b] = wild
    for v in out:
        v.keep = ~v.wild_heading & ~v.wild_position & ~v.undecided
        v.theta[v.flipped] += math.pi
    return out
