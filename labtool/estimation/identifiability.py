"""Can the data identify the parameters, and if not, which motion is missing? (trap 3 of the notes)

Step 1 regresses heading changes on (dphi_R, dphi_L). With its columns scaled
to unit length, the condition number of that regressor says how far the data
are from the three ways it degenerates:

- straight travel only: dphi_R = dphi_L, so only alpha_R + alpha_L = (rR - rL)/b is fixed;
- turning on the spot only: dphi_R = -dphi_L, so only (rR + rL)/b is fixed, and no radius;
- arcs of one curvature only: dphi_R / dphi_L constant, the same singularity at another ratio.

Censi et al. (2013) reject data whose condition number exceeds 75; so does
this module, and it says in words which of the three it is and what to drive.

Positions without a heading (`assess_positions`) have no step 1: the heading is
seen only in the direction of travel, so what fixes the wheelbase is the path's
turning as the positions show it. Their yardstick is the information of the
position-only trajectory model itself (`labtool.estimation.trajectory`) at the
nominal parameters on step 1's two unknowns (alpha_R, alpha_L), the start poses
and the scale profiled out: the same three degeneracies make it singular, the
same limit applies (60 s of the generic path: 10-30; figure8 13; a circle one way
1.6e5; a straight line or a spin: not seen at all), and the wheel-angle
increments say in words which motion is missing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from labtool.estimation.tracks import Track
from labtool.kinematics.params import Params

CONDITION_LIMIT = 75.0
CONDITION_WARN = 30.0
MIN_INCREMENTS = 40
MIN_TURN_SHARE = 0.1  # turning the other way below this share of all turning draws a warning
# Less turning than this in all (rad, nominally) draws a warning whatever the condition number says:
# the condition is scale-free, so a robot that hardly moved passes it, and a few degrees of heading
# error (a tilted rigid body, a camera's heading bias) are then a large share of what fixes b.
MIN_TURNING = 2.0 * math.pi
# The marker's pose on the robot is estimated where the data pin it down this well (predicted std; a
# 1 mm lateral offset moves the radii by about 0.2 %); on a generic path of 100 s it is about 0.05 mm.
MARKER_OFFSET_STD = 0.001  # m
MARKER_YAW_STD = math.radians(0.5)
# s of camera poses in the identification below which the residuals cannot show wheel slip: 30 s
# sessions hid it in 13 of 24 runs and 40-45 s ones in 11 of 36, 60 s ones (59.9 s of poses) never did
# (docs/estimation.md, ml). The one threshold of `labtool plan`, the app's Path step and ml's warning.
SLIP_VISIBLE = 55.0
# rad of turning (nominally, both ways together) below which positions without a heading are said to
# have never turned: their heading is the direction of travel, and a path that does not turn leaves the
# wheelbase to nothing (the condition alone can pass a long straight run's last wobble).
POSITIONS_MIN_TURNING = 0.5
# `curvature_spread` (the spread of the spin index) below which the robot drove one curvature throughout:
# a circle's is 0.00, a square's (straight sides, turns on the spot) 0.29, the generic path's 0.15.
SINGLE_CURVATURE_SPREAD = 0.05


def marker_identified(std: Any) -> bool:
    """Whether a marker pose known to these standard deviations (forward m, left m, yaw rad) is one ml
    fits: where the information pins it down to MARKER_OFFSET_STD and MARKER_YAW_STD (a yaw of NaN:
    a point, which positions without a heading see, has none)."""
    f, lt, yaw = (float(v) for v in std)
    point = math.isnan(yaw)  # positions without a heading: a point, with no yaw to know
    return f <= MARKER_OFFSET_STD and lt <= MARKER_OFFSET_STD and (point or yaw <= MARKER_YAW_STD)


def slip_unseen(seconds: float) -> str | None:
    """Why an identification phase of `seconds` of camera poses is too short to show wheel slip (the
    reason plan, the app and estimate give), or None from SLIP_VISIBLE on."""
    if seconds >= SLIP_VISIBLE:
        return None
    return (
        f"{seconds:.0f} s of camera poses is too short for the residuals to show wheel slip (under "
        f"{SLIP_VISIBLE:.0f} s they cannot), so ml's uncertainty would assume the wheels do not slip: "
        "where they may slip, drive a minute or more"
    )


@dataclass
class Identifiability:
    condition: float
    ok: bool
    message: str
    condition_full: float | None = None
    motion: dict[str, float] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    # Was the marker's pose on the robot estimated (None: no method that could ran)?
    marker: bool | None = None

    def to_json(self) -> dict[str, Any]:
        return {
            "condition": self.condition if math.isfinite(self.condition) else None,
            "condition_full": self.condition_full,
            "ok": self.ok,
            "message": self.message,
            "limit": CONDITION_LIMIT,
            "motion": self.motion,
            "weak": list(self.warnings),
            "marker": self.marker,
        }

    def marker_not_identified(self, sentence: str) -> None:
        """The parameters are identified but the marker's pose is not: the sentence says so."""
        self.marker = False
        if self.ok and not self.message and sentence:
            self.message = sentence[0].upper() + sentence[1:] + "."


def normalised_condition(A: np.ndarray) -> float:
    norms = np.linalg.norm(A, axis=0)
    if A.shape[0] < A.shape[1] or np.any(norms == 0):
        return math.inf
    s = np.linalg.svd(A / norms, compute_uv=False)
    return float(s[0] / s[-1]) if s[-1] > 0 else math.inf


def motion_summary(A: np.ndarray, nominal: Params) -> dict[str, float]:
    """What the robot did, from the wheel-angle increments (rows of A: dphi_R, dphi_L), nominally."""
    d_r, d_l = A[:, 0], A[:, 1]
    ds = 0.5 * (nominal.r_right * d_r + nominal.r_left * d_l)
    dth = nominal.alpha_right * d_r + nominal.alpha_left * d_l
    mag = np.abs(d_r) + np.abs(d_l)
    total = float(mag.sum())
    # Spin index per increment: 0 on a straight line, +-1 turning on the spot.
    spin = np.divide(d_r - d_l, mag, out=np.zeros_like(mag), where=mag > 0)
    mean_spin = float(np.sum(mag * np.abs(spin)) / total) if total > 0 else 0.0
    mean_signed = float(np.sum(mag * spin) / total) if total > 0 else 0.0
    spread = float(np.sqrt(np.sum(mag * (spin - mean_signed) ** 2) / total)) if total > 0 else 0.0
    return {
        "distance": float(np.sum(np.abs(ds))),
        "turn_left": float(np.sum(np.clip(dth, 0, None))),
        "turn_right": float(np.sum(np.clip(-dth, 0, None))),
        "spin_index": mean_spin,
        "curvature_spread": spread,
        "increments": float(A.shape[0]),
    }


def _missing_motion(motion: dict[str, float]) -> str:
    turning = motion["turn_left"] + motion["turn_right"]
    if motion["spin_index"] < 0.5 and turning < 0.5 * max(motion["distance"], 1e-9):  # radius above 2 m
        return (
            "the robot only drove straight, which fixes only (r_right - r_left)/wheelbase: add turns in "
            "both directions (e.g. the generic or figure8 path)"
        )
    if motion["spin_index"] > 0.88:
        return (
            "the robot only turned on the spot, which fixes only (r_right + r_left)/wheelbase and no "
            "radius: add straight travel and arcs (e.g. the generic or spin-and-line path)"
        )
    return (
        "the robot drove arcs of a single curvature, which cannot tell the two wheels apart: vary the "
        "curvature with straight travel and turns both ways (e.g. the generic or figure8 path)"
    )


def assess(A: np.ndarray, nominal: Params, *, what: str = "pose increments") -> Identifiability:
    """Identifiability of the step-1 rows A (n, 2), with one sentence naming what to add."""
    motion = motion_summary(A, nominal) if A.size else {"increments": 0.0}
    n = A.shape[0]
    if n < (2 if what == "motions" else MIN_INCREMENTS):
        need = 2 if what == "motions" else MIN_INCREMENTS
        return Identifiability(
            math.inf,
            False,
            f"only {n} {what} can be used (at least {need} are needed): record longer, and check that the "
            "camera sees the marker and the encoders are read without gaps",
            motion=motion,
        )
    tick_scale = float(np.sum(np.abs(A)))
    if tick_scale <= 1e-9:
        return Identifiability(
            math.inf,
            False,
            "the wheels did not turn during the identification phase: check that the robot moved and that "
            "the encoder columns hold its counts",
            motion=motion,
        )
    cond = normalised_condition(A)
    warnings: list[str] = []
    if not cond <= CONDITION_LIMIT:
        message = _missing_motion(motion)
        return Identifiability(
            cond, False, message[0].upper() + message[1:] + f" (condition {cond:.0f}).", motion=motion
        )
    if cond > CONDITION_WARN:
        warnings.append(
            f"the data are weakly exciting (step-1 condition {cond:.0f}, limit {CONDITION_LIMIT:.0f}): "
            + _missing_motion(motion).split(": ", 1)[-1]
        )
    left, right = motion.get("turn_left", 0.0), motion.get("turn_right", 0.0)
    if left + right < MIN_TURNING:
        total, drove = left + right, motion.get("distance", 0.0)
        warnings.append(
            f"the data are weak: the robot turned only {total:.1f} rad ({math.degrees(total):.0f} degrees) "
            f"in all, {left:.1f} counter-clockwise and {right:.1f} clockwise, and drove {drove:.2f} m, so a "
            "heading error of a few degrees is a large share of what fixes the wheelbase; drive a full "
            "turn or more each way (e.g. the generic or figure8 path)"
        )
    if left + right > 0 and min(left, right) < MIN_TURN_SHARE * (left + right):
        way = "counter-clockwise" if left > right else "clockwise"
        warnings.append(
            f"the robot turned almost only {way}; turns both ways make the estimate robust to a camera "
            "heading error (e.g. the figure8 or generic path)"
        )
    return Identifiability(cond, True, "", motion=motion, warnings=warnings)


def wheel_increments(tracks: list[Track]) -> np.ndarray:
    """The wheel-angle increments (dphi_R, dphi_L) between consecutive camera samples of each track:
    step 1's rows without its headings, what the motion summary reads."""
    rows = [np.column_stack([np.diff(t.phi_r), np.diff(t.phi_l)]) for t in tracks if len(t) > 1]
    return np.vstack(rows) if rows else np.empty((0, 2))


def positions_condition(tracks: list[Track], nominal: Params) -> float:
    """Step 1's condition number for positions without a heading: that of the position-only model's
    information on (alpha_R, alpha_L) at `nominal`, each track's start pose and the scale (r_left)
    profiled out, normalised and square-rooted so that it reads as `normalised_condition` of step 1's
    regressor does (the same limit holds). Infinite where a direction is not seen at all.

    Not the condition of the information on (r_right, r_left, wheelbase) itself: the three are
    0.96-0.99 correlated on any path, with a camera too, and that condition grows with the session's
    length (56 for 60 s of the generic path, 115 for 100 s), so no limit on it separates a good path
    from a circle."""
    from labtool.estimation.trajectory import TrajectoryModel, normal_equations

    model = TrajectoryModel(tracks, heading=False)
    if not model.tracks:
        return math.inf
    z = model.pack(nominal, model.initial_poses(nominal, 0.0, (0.0, 0.0, 0.0)))
    try:
        info = normal_equations(model.each_block(z, (1.0, 1.0))).S
    except np.linalg.LinAlgError:
        return math.inf
    r_l, a_r, a_l = nominal.r_left, nominal.alpha_right, nominal.alpha_left
    # d(r_right, r_left, wheelbase) / d(alpha_R, alpha_L, r_left), from Params.from_alphas.
    jac = np.array(
        [[-r_l / a_l, a_r * r_l / a_l**2, -a_r / a_l], [0.0, 0.0, 1.0], [0.0, r_l / a_l**2, -1.0 / a_l]]
    )
    q = jac.T @ info @ jac
    if not np.all(np.isfinite(q)) or q[2, 2] <= 0:
        return math.inf
    alphas = q[:2, :2] - np.outer(q[:2, 2], q[2, :2]) / q[2, 2]
    d = np.sqrt(np.clip(np.diag(alphas), 0.0, None))
    if not np.all(d > 0):
        return math.inf
    e = np.linalg.eigvalsh(alphas / np.outer(d, d))
    return float(math.sqrt(e[-1] / e[0])) if e[0] > 0 else math.inf


def _missing_positions_motion(motion: dict[str, float]) -> str:
    """What a position-only session lacks, in one clause (for `assess_positions`): every case is some
    turning missing, since the turning as the positions show it is all that fixes the wheelbase."""
    left, right = motion["turn_left"], motion["turn_right"]
    turning = left + right
    if motion["spin_index"] > 0.88:
        return (
            "the robot only turned on the spot, where positions without a heading hardly move, so they "
            "fix no radius and no wheelbase: add straight travel and turns both ways while driving "
            "(e.g. the generic or figure8 path)"
        )
    if turning < 0.5 * max(motion["distance"], 1e-9) or turning < POSITIONS_MIN_TURNING:
        return (
            "the robot never turned while it drove, and positions without a heading see the heading only "
            "as the direction of travel, so without turning they fix neither the wheelbase nor the two "
            "radii apart: add turns in both directions while driving (e.g. the generic or figure8 path)"
        )
    if turning < MIN_TURNING and min(left, right) >= MIN_TURN_SHARE * turning:
        return (
            f"the robot turned only {turning:.1f} rad in all while it drove, too little for positions "
            "without a heading (which see the heading only as the direction of travel) to fix the "
            "wheelbase: add turns of a full turn or more in both directions (e.g. the generic or figure8 "
            "path)"
        )
    if min(left, right) < MIN_TURN_SHARE * turning and motion["curvature_spread"] > SINGLE_CURVATURE_SPREAD:
        return (
            f"the robot turned one way only ({left:.1f} rad counter-clockwise, {right:.1f} clockwise), "
            "which positions without a heading cannot tell the two wheels apart on: add turns the other "
            "way and vary the turning with straight travel (e.g. the generic or figure8 path)"
        )
    return (
        "the robot drove arcs of a single curvature, which positions without a heading cannot tell the "
        "two wheels apart on: vary the turning with straight travel and turns both ways (e.g. the "
        "generic or figure8 path)"
    )


def assess_positions(tracks: list[Track], nominal: Params) -> Identifiability:
    """Identifiability of positions without a heading: the position-only model's information at nominal
    (`positions_condition`), and one sentence naming the motion that is missing."""
    A = wheel_increments(tracks)
    base = assess(A, nominal, what="position increments")
    if A.shape[0] < MIN_INCREMENTS or float(np.sum(np.abs(A))) <= 1e-9:  # too few, or no wheel motion
        return base
    motion = base.motion
    cond = positions_condition(tracks, nominal)
    left, right = motion.get("turn_left", 0.0), motion.get("turn_right", 0.0)
    never_turned = left + right < POSITIONS_MIN_TURNING
    if never_turned or not cond <= CONDITION_LIMIT:
        message = _missing_positions_motion(motion)
        said = f"{cond:.0f}, limit {CONDITION_LIMIT:.0f}" if math.isfinite(cond) else "infinite"
        message = message[0].upper() + message[1:] + f" (position-only condition {said})."
        return Identifiability(cond, False, message, motion=motion)
    warnings = [w for w in base.warnings if not w.startswith("the data are weakly exciting")]
    if cond > CONDITION_WARN:
        warnings.insert(
            0,
            f"the data are weakly exciting (position-only condition {cond:.0f}, limit "
            f"{CONDITION_LIMIT:.0f}): " + _missing_positions_motion(motion).split(": ", 1)[-1],
        )
    return Identifiability(cond, True, "", motion=motion, warnings=warnings)
