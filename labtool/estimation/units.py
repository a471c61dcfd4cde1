"""Are the camera poses and the encoders in the units the session format says? Checked before any fit.

A session from another tool is most often wrong by a unit: headings in
degrees, positions in millimetres, a ticks_per_rev that counts the quadrature
or the gearbox twice. None of these looks wrong to the screen: a heading that
turns 57 times too fast still follows the encoders "plus a slowly varying
offset", and a path 1000 times too long is fitted with radii of 20 m. The fits
then give confident nonsense, and the plausibility warning after them cannot
say which unit is at fault. Two scales, measured directly, can:

- the *heading scale*: the least-squares slope of the camera's heading change
  per frame on the turning the nominal parameters predict from the encoders
  (1 when theta is in radians, 57.3 in degrees); a flip's edges, changes near
  pi, are left out, and so are steps across a camera gap, where the robot may
  have turned unseen;
- the *position scale*: the camera's chord over one-second windows over the
  chord the nominal odometry drives in them, the median over the windows
  that move most (1 when x, y are in metres, 1000 in millimetres). A chord's
  length does not depend on the heading, so a wrong heading unit cannot
  spoil it.

Flipped and wild frames, a few percent of them, hardly move either, and the
nominal parameters (10-30 % off at worst) keep both near 1. Beyond a factor of `LIMIT` (and 3 standard
errors), nothing is fitted: one sentence names the unit when the scale is one
(degrees, millimetres, ...), and ticks_per_rev when both scales are off by the
same factor (the encoders, not the camera, are then out of scale).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from labtool.estimation.stats import mad_sigma, median, wrap_angle
from labtool.kinematics.odometry import increments, integrate
from labtool.kinematics.params import Params

if TYPE_CHECKING:  # the stretches are made by the preparation, whose tracks carry the scales
    from labtool.estimation.preparation.stretches import Stretch

LIMIT = 3.0  # a scale beyond this factor (either way) is a unit error, not a nominal value that is off
SIGNIFICANT = 3.0  # ... by this many standard errors
SAME_FACTOR = 0.25  # both scales off by factors within this fraction of each other: the encoders' scale
UNIT_MATCH = 0.15  # a scale within this fraction of a unit's factor is named as that unit
WINDOW = 1.0  # s: the position windows
MIN_SAMPLES = 20
GAP_STEPS = 1.5  # a step between camera samples longer than this many typical frames spans a gap

HEADING_UNITS = (
    (180.0 / math.pi, "degrees", "multiply it by pi/180"),
    (200.0 / math.pi, "gradians", "multiply it by pi/200"),
    (1.0 / (2.0 * math.pi), "turns", "multiply it by 2 pi"),
)
POSITION_UNITS = (
    (1000.0, "millimetres", "divide them by 1000"),
    (100.0, "centimetres", "divide them by 100"),
    (1.0 / 0.0254, "inches", "multiply them by 0.0254"),
    (1.0 / 0.3048, "feet", "multiply them by 0.3048"),
)


@dataclass(frozen=True)
class Scales:
    """The two scales and their standard errors (nan and inf where the path cannot show one)."""

    heading: float = math.nan
    heading_se: float = math.inf
    position: float = math.nan
    position_se: float = math.inf
    heading_unit: str | None = None  # a unit that explains the headings better than radians do

    def record(self) -> dict[str, float | None]:
        """For results.json's `checks`: the scales, rounded, or None where unmeasured."""
        return {
            "heading_scale": _round(self.heading, self.heading_se),
            "position_scale": _round(self.position, self.position_se),
        }


def measure_scales(stretches: Sequence[Stretch], nominal: Params) -> Scales:
    """Both scales over every gap-free stretch of camera samples (see the module notes)."""
    theta_steps, d_pred, chords = [], [], []
    for s in stretches:
        if s.t.size < 3:
            continue
        # Steps across a camera gap are left out: the robot may have turned any amount unseen.
        dt = np.diff(s.t)
        dth = np.diff(s.theta)
        dpred = nominal.alpha_right * np.diff(s.phi_r) + nominal.alpha_left * np.diff(s.phi_l)
        # A wild cell (1e308) is left to the screen: read in turns it would overflow here.
        step = (dt <= GAP_STEPS * float(median(dt))) & (np.abs(dth) < 1e6) & np.isfinite(dpred)
        theta_steps.append(dth[step])
        d_pred.append(dpred[step])
        chords.append(_chord_ratios(s, nominal))
    h, h_se, unit = math.nan, math.inf, None
    if theta_steps:
        h, h_se, unit = _heading_scale(np.concatenate(theta_steps), np.concatenate(d_pred))
    p, p_se = _median_ratio(np.concatenate(chords) if chords else np.empty(0))
    return Scales(h, h_se, p, p_se, unit)


def _heading_scale(steps: np.ndarray, d_pred: np.ndarray) -> tuple[float, float, str | None]:
    """The heading scale, its standard error, and the unit that explains the headings best (None: radians).

    Each frame's heading change, read in each candidate unit and wrapped, is regressed on the
    predicted turning (least squares through 0: the camera's noise is in the changes, where a
    slope stays unbiased and a ratio does not). In the right unit the changes follow the turning;
    read in a unit too small (degrees as radians, on a robot turning faster than 1.6 degrees a
    frame) they wrap at random. A unit is preferred to radians only when it explains more than
    twice as much (and more than chance on this many frames): a unit that only rescales explains
    exactly as much, and radians then stand, with the scale showing the factor.
    """
    best: tuple[float, float, float, str | None] | None = None  # (explained, scale, se, unit)
    radians = 0.0
    for factor, name in ((1.0, None), *((f, n) for f, n, _ in HEADING_UNITS)):
        fit = _slope(wrap_angle(steps / factor), d_pred)
        if fit is None:
            continue
        k, se, explained = fit
        if name is None:
            radians = explained
            best = (explained, k, se, None)
        elif explained > 2.0 * radians + 10.0 / steps.size and (best is None or explained > best[0]):
            best = (explained, k * factor, se * factor, name)
    if best is None:
        return math.nan, math.inf, None
    return best[1], best[2], best[3]


def _slope(y: np.ndarray, x: np.ndarray) -> tuple[float, float, float] | None:
    """|slope| through 0, its standard error and the fraction of y's sum of squares it explains.

    Changes near pi (a flip's edges, or a wrap) are left out.
    """
    use = (np.abs(y) < 0.5 * math.pi) & np.isfinite(y) & np.isfinite(x)
    x, y = x[use], y[use]
    sxx, syy = float(x @ x), float(y @ y)
    if x.size < MIN_SAMPLES or sxx <= 0 or syy <= 0:
        return None
    k = float(x @ y) / sxx
    resid = y - k * x
    rss = float(resid @ resid)
    return abs(k), math.sqrt(rss / (x.size - 1) / sxx), 1.0 - rss / syy


def _chord_ratios(s: Stretch, nominal: Params) -> np.ndarray:
    """Per window of `WINDOW` s: camera chord over nominal odometric chord, on the windows that move most.

    A chord's length does not depend on the frame it is seen in, so neither the heading nor its unit
    enters; the windows are long enough for the camera's noise to add little to a chord.
    """
    dt = np.diff(s.t)
    lag = max(1, round(WINDOW / float(median(dt)))) if dt.size else 1
    if s.t.size <= lag:
        return np.empty(0)
    ds, dth = increments(theta_right=s.phi_r, theta_left=s.phi_l, params=nominal)
    ox, oy, _ = integrate(ds, dth)
    odo = np.hypot(ox[lag::lag] - ox[:-lag:lag], oy[lag::lag] - oy[:-lag:lag])
    cam = np.hypot(s.x[lag::lag] - s.x[:-lag:lag], s.y[lag::lag] - s.y[:-lag:lag])
    use = (odo > 0) & np.isfinite(cam)
    if not use.any():
        return np.empty(0)
    use &= odo >= median(odo[use])
    return cam[use] / odo[use]


def _median_ratio(r: np.ndarray) -> tuple[float, float]:
    """The median and its standard error (1.25 MAD-sigma over root n); nan, inf on too few."""
    if r.size < 5:
        return math.nan, math.inf
    m = float(median(r))
    return m, 1.25 * mad_sigma(r - m) / math.sqrt(r.size)


def _round(value: float, se: float) -> float | None:
    return round(value, 4) if math.isfinite(value) and math.isfinite(se) else None


def _off(value: float, se: float) -> bool:
    """Beyond LIMIT either way, significantly."""
    if not (math.isfinite(value) and math.isfinite(se)) or value <= 0:
        return False
    return (value - LIMIT) > SIGNIFICANT * se or (1.0 / LIMIT - value) > SIGNIFICANT * se


def _unit(value: float, units: tuple[tuple[float, str, str], ...]) -> tuple[str, str] | None:
    for factor, name, fix in units:
        if abs(value / factor - 1.0) <= UNIT_MATCH:
            return name, fix
    return None


def units_problem(scales: Scales, ticks_per_rev: float) -> tuple[str, str] | None:
    """(check name, sentence for the operator) when a scale shows a unit error, else None."""
    heading_off = _off(scales.heading, scales.heading_se)
    position_off = _off(scales.position, scales.position_se)
    if heading_off and position_off and abs(scales.heading / scales.position - 1.0) <= SAME_FACTOR:
        k = math.sqrt(scales.heading * scales.position)
        way = "large" if k > 1 else "small"
        factor = k if k > 1 else 1.0 / k
        return (
            "encoder_scale",
            f"The camera saw the robot drive and turn {k:.3g} times as far as the encoders say it did "
            f"(with ticks_per_rev {ticks_per_rev:g} and the nominal radii): ticks_per_rev in session.json "
            f"looks {factor:.3g} times too {way} (counts per revolution are encoder counts x quadrature x "
            "gear ratio), or the nominal radii that much too "
            f"{'small' if k > 1 else 'large'}; fix them, then estimate again.",
        )
    if heading_off:
        unit = next(((n, fix) for _, n, fix in HEADING_UNITS if n == scales.heading_unit), None)
        unit = unit or _unit(scales.heading, HEADING_UNITS)
        said = f"The headings in poses.csv change {scales.heading:.3g} times as much as the encoders turned"
        if unit:
            return (
                "heading_scale",
                f"{said}: theta looks like {unit[0]}, and the session format wants radians: {unit[1]}, "
                "then estimate again.",
            )
        return (
            "heading_scale",
            f"{said}: check that theta is in radians, and the nominal wheelbase and ticks_per_rev in "
            "session.json, then estimate again.",
        )
    if position_off:
        unit = _unit(scales.position, POSITION_UNITS)
        said = f"The positions in poses.csv move {scales.position:.3g} times as far as the encoders drove"
        if unit:
            return (
                "position_scale",
                f"{said}: x and y look like {unit[0]}, and the session format wants metres: {unit[1]}, "
                "then estimate again.",
            )
        return (
            "position_scale",
            f"{said}: check that x and y are in metres, the camera's floor calibration, and the nominal "
            "radii and ticks_per_rev in session.json, then estimate again.",
        )
    return None
