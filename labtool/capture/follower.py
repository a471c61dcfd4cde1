"""Closed-loop path following from camera poses.

Open-loop schedules drift away from their plan as soon as the true parameters
differ from the nominal ones -- which is the whole premise of calibrating --
so a long run can carry the robot out of the camera's view. The follower
corrects the commanded wheel speeds toward the planned trajectory with the
tracking law of Kanayama et al. (1990). It costs the estimate nothing: the
estimators use the measured encoder counts, never the commands.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from labtool.kinematics.profiles import RobotProfile
from labtool.planning.paths import Prediction


def _wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


@dataclass
class PathFollower:
    """Wheel commands that bring the robot back onto `plan` (a prediction from the actual start pose).

    Gains: k_x (1/s) on the along-track error, k_y (1/m^2) on the lateral error,
    k_theta (1/m) on the heading error at speed, k_spin (1/s) on the heading
    error when the plan turns in place.
    """

    plan: Prediction
    profile: RobotProfile
    k_x: float = 1.5
    k_y: float = 40.0
    k_theta: float = 4.0
    k_spin: float = 2.0
    stale_after: float = 0.3  # s: an older pose is not used

    def __post_init__(self) -> None:
        nominal = self.profile.nominal
        unit = self.profile.speed_unit
        w_l = self.plan.command_left * unit
        w_r = self.plan.command_right * unit
        self._v = 0.5 * (nominal.r_right * w_r + nominal.r_left * w_l)
        self._w = nominal.alpha_right * w_r + nominal.alpha_left * w_l

    def command(
        self, tau: float, pose: tuple[float, float, float] | None, pose_age: float
    ) -> tuple[float, float] | None:
        """Corrected (left, right) units at phase time tau, or None to fall back to the schedule."""
        if pose is None or pose_age > self.stale_after or tau < 0:
            return None
        k = min(int(tau / (self.plan.t[1] - self.plan.t[0])), self.plan.t.size - 1)
        x_r = float(np.interp(tau, self.plan.t, self.plan.x))
        y_r = float(np.interp(tau, self.plan.t, self.plan.y))
        th_r = float(np.interp(tau, self.plan.t, self.plan.theta))
        v_r, w_r = float(self._v[k]), float(self._w[k])
        x, y, th = pose
        c, s = math.cos(th), math.sin(th)
        e_x = c * (x_r - x) + s * (y_r - y)
        e_y = -s * (x_r - x) + c * (y_r - y)
        e_th = _wrap(th_r - th)
        v = v_r * math.cos(e_th) + self.k_x * e_x
        w = (
            w_r
            + v_r * (self.k_y * e_y + self.k_theta * math.sin(e_th))
            + self.k_spin * math.sin(e_th) * (abs(v_r) < 1e-6)
        )
        nominal = self.profile.nominal
        w_right = (v + 0.5 * w * nominal.wheelbase) / nominal.r_right
        w_left = (v - 0.5 * w * nominal.wheelbase) / nominal.r_left
        left, right = w_left / self.profile.speed_unit, w_right / self.profile.speed_unit
        limit = float(self.profile.experiment_max_units)
        scale = max(abs(left), abs(right)) / limit
        if scale > 1.0:
            left, right = left / scale, right / scale
        return left, right
