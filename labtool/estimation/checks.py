"""Wiring and unit checks that must stop a fit rather than be fitted (trap 4 of the notes).

The unconstrained 4-parameter fit assumes no signs, so its signs tell what is
wrong. For a correctly wired robot seen by a right-handed camera, c11 = rR/2
and c12 = rL/2 are positive (both wheels forward moves the robot forward) and
c21 = alpha_R > 0 > c22 = alpha_L (the right wheel turns it counter-clockwise).
Each way the wiring can be wrong flips a recognisable set of signs:

    swapped left/right columns (or a mirrored camera frame): c21 < 0 < c22, c11, c12 > 0
    both encoders counting backwards:                         c21 < 0 < c22, c11, c12 < 0
    one encoder counting backwards:                           c21, c22 of one sign, c11, c12 of opposite signs
    marker mounted back to front:                             c21 > 0 > c22, c11, c12 < 0

Only signs that are significant (|c| > 4 std) are read, and only on data the
screen has cleaned: a wild frame or an encoder glitch is named as such
(`screening_problem`, `encoder_problem`, `glitch_warning`), never as wiring.
Headings that do not follow the encoders at all (radians logged as degrees, a
marker seen from another robot) are caught by the screen and reported here.

A robot that is not a differential drive, or did not behave like one -- it slid
sideways (pushed, on a slope, on castors or mecanum wheels, a wheel off the
floor), or the poses are of another body -- breaks the model every method fits,
and each method would blame something else (slip, a camera calibration, wild
frames). `lateral_motion` names it first, from the camera alone.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from labtool.estimation.preparation.encoders import Glitch
from labtool.estimation.preparation.grid import CAMERA_GAP_FRAMES
from labtool.estimation.result import FourParamEstimate
from labtool.estimation.stats import mad_sigma, median, moving_median
from labtool.estimation.tracks import TrackSet
from labtool.kinematics.marker import MAX_OFFSET
from labtool.kinematics.params import Params

SIGNIFICANT = 4.0
PLAUSIBLE = 0.3  # an estimate this far (relative) from nominal is worth a warning about units
TOO_MANY_WILD = 0.2  # share of camera frames with wild headings or positions beyond which nothing is fitted
TOO_MANY_FLIPS = 0.45  # share of flipped headings whose branch no check confirmed: a coin toss
TOO_MANY_FLIP_RUNS = 0.2  # flip runs per camera frame beyond which the tracker's front and back mean nothing
TOO_MANY_GLITCHES = 0.01  # share of encoder readings that may be glitches ...
MAX_GLITCHES = 5  # ... or this many, whichever is more


def wiring_problem(four: FourParamEstimate) -> tuple[str, str] | None:
    """(check name, sentence for the operator) when the signs of C show a wiring fault, else None."""
    c = four.c.ravel()
    std = np.sqrt(np.clip(np.diag(four.cov), 0.0, None))
    sig = np.abs(c) > SIGNIFICANT * np.maximum(std, 1e-300)
    sign = np.sign(c)
    c11, c12, c21, c22 = sign
    if not sig.all():
        return None
    if c21 > 0 > c22 and c11 > 0 and c12 > 0:
        return None
    if c21 < 0 < c22 and c11 > 0 and c12 > 0:
        return (
            "swapped_wheels",
            "The right wheel turns the robot clockwise, as the left one should: the left and right encoder "
            "columns look swapped (or the camera frame is mirrored, its heading increasing clockwise); swap "
            "the columns in the driver or fix the camera's floor frame, then record again.",
        )
    if c21 < 0 < c22 and c11 < 0 and c12 < 0:
        return (
            "reversed_encoders",
            "The encoders count backwards while the camera sees the robot move forward: both encoder signs "
            "are reversed; negate the counts in the driver (or check the motor wiring), then record again.",
        )
    if c21 * c22 > 0 and c11 * c12 < 0:
        wheel = "right" if c11 < 0 else "left"
        return (
            f"reversed_{wheel}_encoder",
            f"The {wheel} encoder counts backwards (its wheel moves the robot backwards and turns it the "
            f"wrong way): negate the {wheel} counts in the driver, then record again.",
        )
    if c21 > 0 > c22 and c11 < 0 and c12 < 0:
        return (
            "marker_reversed",
            "The robot moves backwards relative to the camera's heading: the marker's front and back LEDs "
            "are swapped (or both encoders count backwards and the columns are swapped); fix the marker or "
            "the tracker's LED colours, then record again.",
        )
    return (
        "inconsistent_signs",
        f"The fitted wheel coefficients have signs ({', '.join('+' if s > 0 else '-' for s in sign)}) "
        "that no wiring explains: check the encoder columns and signs and the camera frame.",
    )


def screening_fault(trackset: TrackSet) -> tuple[str, str] | None:
    """(kind, sentence) when the camera data are too spoilt to repair, naming the real cause; else None.

    The kinds: `wild_headings`, `flip_runs`, `unconfirmed_flips` (the headings cannot be
    trusted), `wild_positions` (the positions cannot).

    The screen (`labtool.estimation.preparation`) corrects the odd flipped heading
    and drops the odd wild frame; beyond these shares the data cannot be told
    apart from the fault, and fitting them would give confident nonsense.
    Flips are judged by what makes them untrustworthy, not by their number: one
    long flipped stretch whose branch the positions confirm is corrected
    whatever its length, while a tracker that swaps the LEDs every few frames
    (many runs), or flips that only a thin majority of frames oriented, are
    refused.
    """
    s = trackset.stats
    total = int(s.get("poses_ok", 0))
    if not total:
        return None
    wild = int(s.get("wild_headings", 0))
    flips = int(s.get("heading_flips_corrected", 0) + s.get("heading_flips_dropped", 0))
    runs = int(s.get("heading_flip_runs", 0))
    unconfirmed = int(s.get("heading_flips_unconfirmed", 0))
    outliers = int(s.get("outlier_poses_dropped", 0))
    if wild > TOO_MANY_WILD * total:
        return "wild_headings", (
            f"{wild} of {total} camera headings follow neither the turning the encoders show nor its "
            "opposite: check that poses.csv theta is in radians and that the encoders belong to this robot."
        )
    if runs > TOO_MANY_FLIP_RUNS * total:
        return "flip_runs", (
            f"{flips} of {total} camera headings are 180 degrees off, in {runs} separate runs: the tracker "
            "swaps the marker's front and back LEDs so often that which is which means nothing; fix its "
            "LED colours or thresholds, then record again."
        )
    if unconfirmed > TOO_MANY_FLIPS * total:
        return "unconfirmed_flips", (
            f"{unconfirmed} of {total} camera headings are 180 degrees off and neither the positions nor "
            "the frames around tell which way the marker points: front and back are a coin toss; fix the "
            "tracker's LED colours or thresholds, then record again."
        )
    if outliers > TOO_MANY_WILD * total:
        return "wild_positions", (
            f"{outliers} of {total} camera poses are far from where the encoders put the robot: too many "
            "wild frames (reflections, another marker, a tracker that loses the LEDs) to tell the robot's "
            "track; fix the tracking (lighting, thresholds, the arena), then record again."
        )
    return None


def screening_problem(trackset: TrackSet) -> str | None:
    """The sentence of `screening_fault`, or None."""
    fault = screening_fault(trackset)
    return fault[1] if fault else None


# What a fit on degenerate data raises from inside numpy (a singular system, a zero division): the
# pipeline turns it into the sentence of `degenerate` at the method's boundary, never a traceback.
DEGENERATE = (np.linalg.LinAlgError, ZeroDivisionError, FloatingPointError)


def degenerate(trackset: TrackSet, method: str, exc: BaseException) -> str:
    """Why a method's system came out singular on these tracks, in the words of the data: what is
    missing (poses, distinct times, wheel motion, camera motion), with the method and numpy's word."""
    n, times = trackset.n_poses, set()
    for tr in trackset.tracks:
        times.update(np.unique(tr.t).tolist())
    moved = sum(float(np.ptp(tr.phi_r) + np.ptp(tr.phi_l)) for tr in trackset.tracks if len(tr))
    if n < 3 or len(times) < 3:
        what = f"only {n} camera pose(s) at {len(times)} distinct time(s) can be used"
    elif moved <= 0:
        what = "the wheels did not turn while the camera saw the robot"
    else:
        what = "the motion the camera and the encoders saw together does not excite the fit"
    return (
        f"{method}'s equations are singular ({exc or type(exc).__name__}): {what}; record an identification "
        "phase in which the robot drives and turns both ways with the camera on, and check the time stamps."
    )


def camera_still(trackset: TrackSet) -> str | None:
    """A sentence when the camera poses hardly move while the encoders say the robot drove and turned:
    a frozen stream (a tracker or motion capture that lost the robot and repeats its last pose) or
    another body's; fitted, its poses give radii of zero, which the wiring check would then blame."""
    nominal = trackset.nominal
    drove = turned = spread = swept = 0.0
    for tr in trackset.tracks:
        if len(tr) < 2:
            continue
        ds_r, ds_l = np.diff(tr.phi_r) * nominal.r_right, np.diff(tr.phi_l) * nominal.r_left
        drove += float(np.sum(np.abs(0.5 * (ds_r + ds_l))))
        turned += float(np.sum(np.abs(ds_r - ds_l))) / nominal.wheelbase
        spread = max(spread, float(np.hypot(np.ptp(tr.x), np.ptp(tr.y))))
        swept = max(swept, float(np.ptp(tr.theta)))
    if drove + 0.5 * nominal.wheelbase * turned < 0.1 or spread > 0.02 * drove or swept > 0.02 * turned:
        return None
    return (
        f"The camera poses hardly move (within {spread * 1000:.1f} mm and {math.degrees(swept):.1f} "
        f"degrees) while the encoders say the robot drove {drove:.2f} m and turned "
        f"{math.degrees(turned):.0f} degrees: "
        "the pose stream is frozen (a tracker or motion capture that lost the robot and repeats its last "
        "pose) or of another body; check it, then record again."
    )


def encoder_problem(glitches: Sequence[Glitch], readings: int) -> str | None:
    """A sentence when the encoder counts jump too often to be trusted (an encoder or link fault)."""
    if len(glitches) > max(MAX_GLITCHES, TOO_MANY_GLITCHES * readings):
        return (
            f"{len(glitches)} of {readings} encoder readings jump by more than the wheels can turn: the "
            "encoder or its link is faulty (garbled replies, a counter that skips); check the cable, the "
            "baud rate and the driver, then record again."
        )
    return None


def glitch_warning(glitches: Sequence[Glitch]) -> str | None:
    if not glitches:
        return None
    worst = max(glitches, key=lambda g: abs(g.ticks))
    return (
        f"{len(glitches)} encoder reading(s) changed faster than the wheels can turn (worst: "
        f"{worst.describe()}): encoder glitches (a garbled reply, a counter that skips), left out of "
        "every fit; not a camera gap and not the wiring"
    )


def plausibility(params: Params, nominal: Params, method: str) -> str | None:
    rel = params.as_array() / nominal.as_array() - 1.0
    worst = int(np.argmax(np.abs(rel)))
    if abs(rel[worst]) > PLAUSIBLE:
        name = ("r_right", "r_left", "wheelbase")[worst]
        return (
            f"{method}: {name} is {rel[worst] * 100:+.0f} % from nominal; check the units (metres, radians), "
            "ticks_per_rev and the camera scale before trusting it"
        )
    return None


# --------------------------------------------------------------------------- lateral motion

LATERAL_WINDOW = 1.0  # s: the camera's sideways travel is summed over windows this long
LATERAL_Z = 5.0  # a window's sideways travel beyond this many of its noise's std is motion, not noise ...
DRIFT_Z = 3.0  # ... and, from a drifting source, this many times the root of its steps' squares ...
DRIFTING = 6.0  # a source drifts whose windows spread (robustly) this many times their noise's std
LATERAL_OF_TRAVEL = 0.1  # ... if it is also more than this share of the wheels' travel in the window ...
LATERAL_MIN_SPEED = 0.002  # ... and more than this many m/s
LATERAL_SHARE = 0.03  # a share of the windows' time sliding sideways beyond which nothing is fitted
MIN_LATERAL_WINDOWS = 8
MAX_SKEW = math.sin(math.radians(30.0))  # the most a camera heading is taken to be off the travel direction
LATERAL_MEDIAN = 9  # camera samples in the running median the windows' ends are read through
# The std of a running median of LATERAL_MEDIAN white samples, over theirs (1.2533 / 3 asymptotically;
# rounded up, so that the bar errs high).
MEDIAN_GAIN = 0.45


@dataclass
class Lateral:
    """How much of the time the body slid sideways, as the camera saw it, and how fast.

    `offset` and `skew` are what the robust fit took for a camera point off the centre of
    rotation (m: sideways travel per radian turned) and for a heading off the direction of
    travel (sideways travel per metre driven): neither is sliding.
    """

    windows: int = 0
    seconds: float = 0.0
    sliding: int = 0  # windows
    sliding_seconds: float = 0.0
    speed: float = 0.0  # m/s: the median sideways speed of the windows that slid
    offset: float = 0.0
    skew: float = 0.0
    noise: float = 0.0  # m: the median std of a window's sideways travel from the camera's noise
    times: list[tuple[float, float]] = field(default_factory=list)  # (start, end) of windows that slid

    @property
    def share(self) -> float:
        return self.sliding_seconds / self.seconds if self.seconds > 0 else 0.0

    @property
    def verdict(self) -> str:
        """ok, sideways (named, fitted all the same) or refused (the fit would be spoilt)."""
        if self.windows < MIN_LATERAL_WINDOWS or not self.sliding:
            return "ok"
        return "refused" if self.share > LATERAL_SHARE else "sideways"

    def record(self) -> dict[str, Any]:
        """results.json's `checks.lateral_motion`."""
        return {
            "verdict": self.verdict,
            "share": round(self.share, 4),
            "seconds": round(self.sliding_seconds, 2),
            "speed": round(self.speed, 5),
            "windows": self.windows,
            "limit": LATERAL_SHARE,
        }

    def sentence(self, *, refused: bool = False) -> str:
        """What the camera saw, in one sentence, with what to do; '' when it saw nothing sideways.

        `refused`: worded as the reason nothing was fitted, whatever the share (another check
        refused the data for what the sliding did to them)."""
        if self.verdict == "ok":
            return ""
        what = (
            f"the robot moved sideways {self.share * 100:.0f} % of the time ({self.sliding_seconds:.1f} s "
            f"of {self.seconds:.0f} s, at {self.speed * 1000:.0f} mm/s across its heading), which no "
            "differential drive does"
        )
        why = (
            "it slid or was pushed (a slope, castors, mecanum wheels, a wheel off the floor), or the poses "
            "are of another body"
        )
        if refused or self.verdict == "refused":
            return (
                f"{what[0].upper()}{what[1:]}: {why}; that spoils every fit, so nothing was fitted: record "
                "again on level floor with the wheels gripping, or check that the pose stream is this "
                "robot's."
            )
        return f"{what}: {why}; the fits take it for noise, which it is not"


# What other checks and fits blame for residuals they cannot explain, and the words that blame the
# sideways motion instead, once `lateral_motion` has seen it.
LATERAL_BLAMES = (
    ("wheel slip or a camera calibration error", "the robot's sideways motion (checks.lateral_motion)"),
    ("look for reflections, a lost marker or wheel slip", "the robot moved sideways (checks.lateral_motion)"),
    (
        "is the marker centred on the wheel axle? do the wheels slip in turns?",
        "the robot moved sideways, which no differential-drive model has (checks.lateral_motion)",
    ),
    (
        "if it is not, do the wheels slip in turns?",
        "if it is not, the robot moved sideways (checks.lateral_motion)",
    ),
    (
        "(wild frames: a reflection, another marker, a tracker that lost the LEDs), not a wiring fault",
        "(the robot moved sideways, checks.lateral_motion), not a wiring fault",
    ),
)


def blame_lateral(warnings: list[str], lateral: Lateral | None) -> list[str]:
    """The warnings with every other cause given for unexplained residuals replaced by the sideways
    motion, when `lateral_motion` saw some (none of those causes then needs looking for first)."""
    if lateral is None or lateral.verdict == "ok":
        return warnings
    out = []
    for w in warnings:
        for said, instead in LATERAL_BLAMES:
            w = w.replace(said, instead)
        out.append(w)
    return out


def lateral_motion(trackset: TrackSet) -> Lateral:
    """The body's sideways travel per window, beyond what a camera point off the axle explains.

    Across its heading a differential drive does not move. The camera's point does when it is
    off the centre of rotation: a point f ahead of the axle moves sideways by f per radian
    turned (turning on the spot it circles), and a heading yaw off the travel direction moves
    it sideways by sin(yaw) per metre driven. So each window's sideways travel L is fitted, over
    all windows and robustly (sliding is the exception sought), as L = f dtheta + k ds with
    dtheta and ds the camera's own turning and travel: the offset is whatever the marker's, or
    the skid point of a skid-steer, is. What is left beyond the camera's noise (from its
    second differences, so that no amount of sliding can raise the bar), a tenth of the
    wheels' travel and 2 mm/s is sliding -- unless the steps themselves are so large that
    their sum is what a random walk of them would reach: a pose source that drifts (lidar
    odometry, slip seen as a random walk) moves sideways step by step in no lasting direction,
    while a body that slides keeps going one way. A window of n steps sliding at s a step sums
    to n s, the root of its steps' squares to about root(n) s: where the windows spread far
    beyond the camera's noise (DRIFTING: a source that drifts, or a body that slides most of
    the time), sliding is a sum more than DRIFT_Z times that root, which a drift's sum reaches
    in 0.3 % of the windows. With a noisy camera the price is sensitivity: 20 steps of 2 mm
    noise hide a slide of 30 mm/s there.

    The travel is summed step by step along the mid-step heading (an exact arc's chord lies
    along it), and read at each window's ends through a running median: a wild frame jumps out
    and back, which the median does not follow, while sliding stays. Steps across a camera gap
    are summed but their windows left out, as the robot may have done anything unseen.
    """
    noise_xy, noise_th = _camera_noise(trackset)
    nominal = trackset.nominal
    parts: list[tuple[list[np.ndarray], np.ndarray, np.ndarray]] = []
    rows: list[np.ndarray] = []
    for tr in trackset.tracks:
        if len(tr) < 2 * LATERAL_MEDIAN:
            continue
        dt = np.diff(tr.t)
        gap = dt > CAMERA_GAP_FRAMES * float(median(dt))
        # The heading through a running median too: a wild frame's heading would turn its jump out and
        # its jump back by different angles, and leave a sideways step that stays.
        theta = moving_median(tr.theta, LATERAL_MEDIAN, edges="trend")
        mid = 0.5 * (theta[1:] + theta[:-1])
        dx, dy = np.diff(tr.x), np.diff(tr.y)
        c, s = np.cos(mid), np.sin(mid)
        along, across = dx * c + dy * s, dy * c - dx * s
        wheels = 0.5 * np.abs(np.diff(tr.phi_r)) * nominal.r_right
        wheels += 0.5 * np.abs(np.diff(tr.phi_l)) * nominal.r_left
        # Steps across a camera gap are summed (a position is a position: a wild frame's jump out must
        # meet its jump back), and the windows holding one are left out of the judgement.
        steps = [across, np.diff(theta), along, wheels, dt, along**2, gap.astype(float)]
        cum = [np.concatenate(([0.0], np.cumsum(v))) for v in steps]
        for k in range(3):  # what the camera saw: read through the running median
            cum[k] = moving_median(cum[k], LATERAL_MEDIAN, edges="trend")
        edges = np.flatnonzero(np.diff(np.floor((tr.t - tr.t[0]) / LATERAL_WINDOW), prepend=-1.0) > 0)
        edges = np.append(edges, len(tr) - 1) if edges[-1] != len(tr) - 1 else edges
        a, b = edges[:-1], edges[1:]
        rows.append(np.column_stack([v[b] - v[a] for v in cum] + [b - a, tr.t[a], tr.t[b]]))
        parts.append((steps[:3], a, b))
    out = Lateral()
    if not rows:
        return out
    w = np.vstack(rows)
    # Windows a track's end cuts short, and those across a camera gap, are left out.
    full = (w[:, 4] > 0.5 * LATERAL_WINDOW) & (w[:, 6] == 0)
    out.windows, out.seconds = int(full.sum()), float(w[full, 4].sum())
    if out.windows < MIN_LATERAL_WINDOWS:
        return out
    coef = _offset_and_skew(w[full, 1:3], w[full, 0])
    resid = w[:, 0] - w[:, 1:3] @ coef
    sigma = np.sqrt(2.0 * (MEDIAN_GAIN * noise_xy) ** 2 + noise_th**2 * w[:, 5])
    # A pose source whose windows spread far beyond its noise drifts (or the body slides most of the
    # time): there a window's sum must also beat the random walk of its own steps, beyond the offset.
    drift = np.zeros(w.shape[0])
    if mad_sigma(resid[full] - median(resid[full])) > DRIFTING * float(median(sigma[full])):
        own = []
        for (across, dtheta, along), a, b in parts:
            r = across - coef[0] * dtheta - coef[1] * along
            sq = np.concatenate(([0.0], np.cumsum(r * r)))
            own.append(sq[b] - sq[a])
        drift = np.sqrt(np.concatenate(own))
    bar = np.maximum.reduce(
        [LATERAL_Z * sigma, DRIFT_Z * drift, LATERAL_OF_TRAVEL * w[:, 3], LATERAL_MIN_SPEED * w[:, 4]]
    )
    slid = full & (np.abs(resid) > bar)
    out.offset, out.skew = float(coef[0]), float(coef[1])
    out.noise = float(median(sigma[full]))
    out.sliding = int(slid.sum())
    out.sliding_seconds = float(w[slid, 4].sum())
    if out.sliding:
        out.speed = float(median(np.abs(resid[slid]) / w[slid, 4]))
        out.times = [(float(a), float(b)) for a, b in w[slid][:, 8:10]]
    return out


def _offset_and_skew(A: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The robust fit of the sideways travel on (turning, travel), within what a marker can be: an offset
    within MAX_OFFSET of the axle and a yaw within MAX_SKEW. On a path of spins only, the camera point's
    travel is its circle, itself proportional to the turning, and the two columns cannot be told
    apart: unbounded, the skew takes the sliding in (4.6 m sideways per metre, on spins that slid 30 %
    of the time)."""
    coef = _robust_fit(A, y)
    if abs(coef[1]) > MAX_SKEW:
        k = math.copysign(MAX_SKEW, coef[1])
        coef = np.array([_robust_fit(A[:, :1], y - k * A[:, 1])[0], k])
    if abs(coef[0]) > MAX_OFFSET:
        f = math.copysign(MAX_OFFSET, coef[0])
        coef = np.array([f, _robust_fit(A[:, 1:], y - f * A[:, 0])[0]])
    return coef


def _robust_fit(A: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Least squares of y on A, reweighted (Tukey's biweight on the residuals' robust scale): the
    windows that slid, however far, stop pulling the offset and skew."""
    coef = np.linalg.lstsq(A, y, rcond=None)[0]
    for _ in range(10):
        r = y - A @ coef
        scale = mad_sigma(r - median(r)) or float(np.std(r)) or 1e-12
        u = r / (4.685 * scale)
        wt = np.where(np.abs(u) < 1.0, (1.0 - u**2) ** 2, 0.0)
        if np.count_nonzero(wt) < A.shape[1] + 2:
            break
        sw = np.sqrt(wt)
        new = np.linalg.lstsq(A * sw[:, None], y * sw, rcond=None)[0]
        if np.allclose(new, coef, rtol=1e-9, atol=1e-12):
            coef = new
            break
        coef = new
    return coef


def _camera_noise(trackset: TrackSet) -> tuple[float, float]:
    """The camera's position (m per axis) and heading (rad) noise, from second differences: a smooth
    motion, sliding included, hardly has any at the camera's rate, white noise has 6 sigma^2.
    The heading's is taken after the turning the encoders predict, which takes the turns out."""
    nominal = trackset.nominal
    d2xy, d2th = [], []
    for tr in trackset.tracks:
        if len(tr) < 3:
            continue
        d2xy += [np.diff(tr.x, 2), np.diff(tr.y, 2)]
        rest = tr.theta - (nominal.alpha_right * tr.phi_r + nominal.alpha_left * tr.phi_l)
        d2th.append(np.diff(rest, 2))
    if not d2xy:
        return 0.0, 0.0
    return (
        mad_sigma(np.concatenate(d2xy)) / math.sqrt(6.0),
        mad_sigma(np.concatenate(d2th)) / math.sqrt(6.0),
    )
