"""How well a planned path would identify the parameters, before the robot moves.

A path's predicted trajectory (`labtool.planning.paths.predict`: the commands dead-
reckoned with nominal parameters) stands in for a session: sampled at the
camera rate it gives the Cramér-Rao bound of the estimate the run would
allow, for the expected camera noise. That is the uncertainty to expect from
the best estimator, and the condition number of its information says
whether some combination of the parameters would stay unidentified.
Shared by the TUI's Path step and anything else that plans before driving.

The bound is that of the model ml will fit: with the marker's pose on the
robot (forward, left, yaw) among the unknowns where the path's information
predicts ml would fit it (a std of at most MARKER_OFFSET_STD and
MARKER_YAW_STD, as ml decides), else with the marker known. Where the wheels
are expected to slip (a level measured on an earlier session of the robot:
`noise.slip_m_per_sqrt_m` of its results), the bound is that of ml's model with
slip (labtool/estimation/slip/fit.py), which on a Khepera II at 1 mm per root
metre is 2.7 / 2.7 / 10 times the white-noise one: without it, a plan promises
what slip will not allow. An identification shorter than SLIP_VISIBLE is
flagged: its residuals could not show wheel slip.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from labtool.estimation.crlb import Bound, cramer_rao, cramer_rao_with_marker
from labtool.estimation.identifiability import assess_positions, marker_identified, slip_unseen
from labtool.estimation.tracks import Track
from labtool.kinematics.params import PARAM_NAMES
from labtool.kinematics.profiles import RobotProfile
from labtool.planning.arena import Arena
from labtool.planning.choice import PhasePlan
from labtool.planning.paths import Prediction, check_path, planned_schedule, predict

DEFAULT_SIGMA_XY = 0.002  # m, a good overhead camera (docs/background/estimation.md)
DEFAULT_SIGMA_THETA = math.radians(1.5)
DEFAULT_CAMERA_PERIOD = 0.05
# The three parameters are 0.96-0.99 correlated, so even good paths give conditions near 1e4
# (generic 1.4e4, figure8 7.8e3, spin-and-line 2.3e3 for 100 s); a circle, a straight line or a
# spin alone give 1e14 or more: one combination of the parameters is not seen at all.
MAX_CONDITION = 1e8


MARKER_NAMES = ("forward", "left", "yaw")


@dataclass(frozen=True)
class PlannedBound:
    std: dict[str, float]  # CRLB standard deviation per parameter (m), of the model ml would fit
    condition: float
    ok: bool
    message: str
    # Would ml fit the marker's pose on the robot (and so `std` is the bound with it)?
    marker: bool = False
    marker_std: dict[str, float] = field(default_factory=dict)  # its predicted bound: m, m, rad
    std_marker_known: dict[str, float] = field(default_factory=dict)  # the bound with the marker known
    marker_note: str = ""  # why ml would assume the configured marker, where it would
    seconds: float = 0.0  # of camera poses the identification would give
    slip_note: str | None = None  # why they are too few to show wheel slip (identifiability.slip_unseen)
    slip: float = 0.0  # m per root metre rolled: the slip `std` assumes (0: the white-noise bound)


def prediction_track(prediction: Prediction, phase: str, camera_period: float, heading: bool = True) -> Track:
    """The prediction as a noise-free track seen by a camera every `camera_period` seconds; without
    `heading`, as a positioning system sees it (theta NaN: the positions-only model's rows)."""
    t = prediction.t
    cam_t = np.arange(t[0], t[-1], camera_period)
    theta = np.interp(cam_t, t, prediction.theta) if heading else np.full(cam_t.size, np.nan)
    return Track(
        phase,
        t,
        prediction.right,
        prediction.left,
        cam_t,
        np.interp(cam_t, t, prediction.x),
        np.interp(cam_t, t, prediction.y),
        theta,
        np.interp(cam_t, t, prediction.right),
        np.interp(cam_t, t, prediction.left),
    )


def planned_bound(
    predictions: Sequence[Prediction],
    profile: RobotProfile,
    *,
    sigma_xy: float = DEFAULT_SIGMA_XY,
    sigma_theta: float = DEFAULT_SIGMA_THETA,
    camera_period: float = DEFAULT_CAMERA_PERIOD,
    slip: float = 0.0,
    heading: bool = True,
) -> PlannedBound:
    """The CRLB of the identification data these predictions would give, for the model ml would fit
    on them (the marker's pose estimated where the information pins it down; the wheels' slip, m per
    root metre, where `slip` > 0). Without `heading`, for positions only (a UWB tag, a total station):
    the bound of the positions-only model (with `slip`, of the model with slip on positions: x and y
    rows, each pose's heading a nuisance), and whether the path turns enough is what ml's
    identifiability check (`assess_positions`) would say, which the full condition cannot tell."""
    tracks = [prediction_track(p, "identification", camera_period, heading) for p in predictions]
    # (in ml's windows past 180 s, as `estimate` reports it; the model with slip below is of whole
    # tracks, as its fit is)
    known = cramer_rao(tracks, profile.nominal, sigma_xy, sigma_theta)
    with_marker = cramer_rao_with_marker(tracks, profile.nominal, sigma_xy, sigma_theta)
    marker_std = [float(v) for v in with_marker.marker_std]
    positions = None if heading else assess_positions(tracks, profile.nominal)
    known_ok = math.isfinite(known.condition) and known.condition < MAX_CONDITION
    if positions is not None:
        known_ok = known_ok and positions.ok
    fitted = known_ok and marker_identified(marker_std)
    bound = with_marker.bound if fitted else known
    if slip > 0 and known_ok:
        from labtool.estimation.slip.factors import Noise  # scipy: not at the app's start-up
        from labtool.estimation.slip.fit import MIN_SLIP
        from labtool.estimation.slip.fit import bound as slip_bound

        noise = Noise(sigma_xy, sigma_theta, slip**2, MIN_SLIP)
        cov = slip_bound(tracks, profile.nominal, noise, (0.0, 0.0, 0.0) if fitted else None)
        # Whether the path separates the parameters is the path's: the condition stays the white one's.
        bound = Bound(cov, bound.condition)
    std = dict(zip(PARAM_NAMES, (float(v) for v in bound.std), strict=True))
    ok = math.isfinite(bound.condition) and bound.condition < MAX_CONDITION
    message = (
        ""
        if ok
        else "the path cannot separate the parameters: add turns both ways and straight travel "
        "(a generic or figure8 path does both)"
    )
    if positions is not None and not positions.ok:  # the turning positions without a heading need
        ok, message = False, positions.message[0].lower() + positions.message[1:].rstrip(".")
    note = ""
    if ok and not fitted:
        offset = max(marker_std[0], marker_std[1])
        known_to = f" (it would be known to ± {offset * 1000:.1f} mm)" if math.isfinite(offset) else ""
        note = (
            "the path does not turn enough to tell the marker's offset from the axle from the wheel radii"
            f"{known_to}: ml would assume the configured marker; a longer path with turns both ways "
            "(generic, figure8) identifies it"
        )
    seconds = sum(float(t.t[-1] - t.t[0]) for t in tracks if len(t) > 1)
    return PlannedBound(
        std,
        float(bound.condition),
        ok,
        message,
        marker=fitted,
        marker_std=dict(zip(MARKER_NAMES, marker_std, strict=True)),
        std_marker_known=dict(zip(PARAM_NAMES, (float(v) for v in known.std), strict=True)),
        marker_note=note,
        seconds=seconds,
        slip_note=slip_unseen(seconds),
        slip=slip,
    )


def predict_phases(
    plans: Sequence[PhasePlan],
    profile: RobotProfile,
    *,
    arena: Arena | None,
    pose0: tuple[float, float, float],
    period: float = 0.06,
    checked: bool = True,
) -> list[tuple[str, Prediction]]:
    """Each phase predicted from where the previous one ends, checked as the engine will check it.

    Raises `PathRejected` (the engine's own reason) for the first phase that
    breaks a limit or leaves the arena; `checked=False` predicts without
    checking, to show a refused path where it would go.
    """
    out: list[tuple[str, Prediction]] = []
    start = pose0
    for plan in plans:
        schedule = planned_schedule(plan.schedule)
        if schedule is None:
            continue  # the operator's arrow keys cannot be predicted
        if checked:
            prediction = check_path(schedule, profile, arena=arena, pose0=start, period=period)
        else:
            prediction = predict(schedule, profile, pose0=start, period=period)
        out.append((plan.name, prediction))
        start = (float(prediction.x[-1]), float(prediction.y[-1]), float(prediction.theta[-1]))
    return out
