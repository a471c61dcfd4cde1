"""How well a planned path would identify the parameters, before the robot moves.

A path's predicted trajectory (`labtool.planning.paths.predict`: the commands dead-
reckoned with nominal parameters) stands in for a session: sampled at the
camera rate it gives the Cramér-Rao bound of the estimate the run would
allow, for the expected camera noise. That is the uncertainty to expect from
the best estimator, and the condition number of its information says
whether some combination of the parameters would stay unidentified.
Shared by the TUI's Path step and anything else that plans before driving.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from labtool.estimation.crlb import cramer_rao
from labtool.estimation.tracks import Track
from labtool.kinematics.params import PARAM_NAMES
from labtool.kinematics.profiles import RobotProfile
from labtool.planning.arena import Arena
from labtool.planning.choice import PhasePlan
from labtool.planning.paths import Prediction, SpeedSchedule, check_path, predict

DEFAULT_SIGMA_XY = 0.002  # m, a good overhead camera (docs/background/estimation.md)
DEFAULT_SIGMA_THETA = math.radians(1.5)
DEFAULT_CAMERA_PERIOD = 0.05
# The three parameters are 0.96-0.99 correlated, so even good paths give conditions near 1e4
# (generic 1.4e4, figure8 7.8e3, spin-and-line 2.3e3 for 100 s); a circle, a straight line or a
# spin alone give 1e14 or more: one combination of the parameters is not seen at all.
MAX_CONDITION = 1e8


@dataclass(frozen=True)
class PlannedBound:
    std: dict[str, float]  # CRLB standard deviation per parameter (m)
    condition: float
    ok: bool
    message: str


def prediction_track(prediction: Prediction, phase: str, camera_period: float) -> Track:
    """The prediction as a noise-free track seen by a camera every `camera_period` seconds."""
    t = prediction.t
    cam_t = np.arange(t[0], t[-1], camera_period)
    return Track(
        phase,
        t,
        prediction.right,
        prediction.left,
        cam_t,
        np.interp(cam_t, t, prediction.x),
        np.interp(cam_t, t, prediction.y),
        np.interp(cam_t, t, prediction.theta),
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
) -> PlannedBound:
    """The CRLB of the identification data these predictions would give."""
    tracks = [prediction_track(p, "identification", camera_period) for p in predictions]
    bound = cramer_rao(tracks, profile.nominal, sigma_xy, sigma_theta)
    std = dict(zip(PARAM_NAMES, (float(v) for v in bound.std), strict=True))
    ok = math.isfinite(bound.condition) and bound.condition < MAX_CONDITION
    message = (
        ""
        if ok
        else "the path cannot separate the parameters: add turns both ways and straight travel "
        "(a generic or figure8 path does both)"
    )
    return PlannedBound(std, float(bound.condition), ok, message)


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
        if not isinstance(plan.schedule, SpeedSchedule):
            continue  # the operator's arrow keys cannot be predicted
        if checked:
            prediction = check_path(plan.schedule, profile, arena=arena, pose0=start, period=period)
        else:
            prediction = predict(plan.schedule, profile, pose0=start, period=period)
        out.append((plan.name, prediction))
        start = (float(prediction.x[-1]), float(prediction.y[-1]), float(prediction.theta[-1]))
    return out
