"""The odometry's non-systematic error as a session measured it: diff_drive_controller's covariances.

Calibration removes the systematic error; what is left is random, mostly wheel slip. The model
is the one the simulated world uses (drivers/sim/world.py): each wheel's travel gains a random
error of variance `k` per metre it rolls (m²/m; the simulator's `slip` is sqrt(k)). Over a
stretch in which the two wheels roll W metres together, the path length gains variance k W / 4
and the heading k W / b². So one number, k, gives the noise per metre driven (W = 2 m) and per
radian turned on the spot (W = b).

Where ml fitted the model with slip (docs/estimation.md; results.json `noise.slip_m_per_sqrt_m`), k
is its estimate: the likelihood's own, from every pose of the identification, with or without
headings (positions from UWB or a total station too), where the validation sees one random walk
(on 300 simulated positions sessions at 1 mm/sqrt(m) it was within 0.65-1.11 of the truth in 80 %,
docs/benchmarks.md). Otherwise k is measured twice, and the larger is kept (a covariance that is
too small makes a filter trust the odometry more than it deserves):

- from the fit: the paper method's increment fits find a white increment noise beyond the
  camera's when the residuals show one (`slip_xy`, `slip_theta` per increment, else 0):
  k = 4 n slip_xy² / W and k = b² n slip_theta² / W over its n increments and W of travel;
- from the validation: the calibrated odometry's heading error on data the fit never saw grows
  as a random walk, E[H²] = sigma_theta² + k W(t) / b², where sigma_theta is the pose source's
  heading noise that the ml residuals measure; the mean of H² is the validation's heading_rms², so
  k = b² (heading_rms² - sigma_theta²) / mean W(t). (The increments between camera frames are too
  short for the fit to see a slip that the validation sees plainly, so this is usually the one.)

When the validation error does not exceed the pose source's noise by twice its standard error,
the session cannot see the slip; k is then that bound, and the export says it is one. Both ways
need headings: a pose source of positions only (UWB, a total station) measures no heading noise
and paper does not run on it, so such a session's noise without the model with slip is
`Unmeasured`, and the export says why rather than blaming a validation it has. The sentences name
the pose source as the tables do (`tables.pose_source_noun`): motion capture's noise is not a
camera's.

The ROS covariances: `pose_covariance_diagonal` holds the variance the odometry adds per metre
driven (x, y) and per radian turned (yaw) -- diff_drive_controller publishes the numbers as they
are, so a consumer that integrates them must scale them by the motion; z, roll and pitch are not
measured by a planar odometry (1e6, ROS's "unknown"). `twist_covariance_diagonal` is the
variance of the velocities that the controller averages over WINDOW seconds (its default
velocity_rolling_window_size of 10 updates at 50 Hz), at the session's mean wheel speed; it
scales as 1/window.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from labtool.export.tables import modelled_slip, pose_source_noun
from labtool.kinematics.params import Params
from labtool.session.data import Phase, SessionData

WINDOW = 0.2  # s: diff_drive_controller's velocity rolling window (10 updates at 50 Hz)
UNKNOWN = 1e6  # ROS's convention for a component that is not measured


@dataclass(frozen=True)
class OdometryNoise:
    """The wheel-slip variance k (m² per metre of wheel travel), how it was found, and its ROS form."""

    k: float
    measured: bool  # False: an upper bound (the session could not see the slip)
    source: str  # a sentence: where k came from
    wheelbase: float
    wheel_rate: float  # m/s of wheel travel (both wheels) in the identification data
    k_fit: float | None = None
    k_validation: float | None = None

    @property
    def slip(self) -> float:
        """sqrt(k): m of wheel travel per sqrt(m) rolled, the simulator's `slip`."""
        return math.sqrt(self.k)

    @property
    def path_per_metre(self) -> float:
        return self.k / 2.0  # m² per metre driven straight (W = 2 m)

    @property
    def heading_per_metre(self) -> float:
        return 2.0 * self.k / self.wheelbase**2  # rad² per metre driven straight

    @property
    def heading_per_radian(self) -> float:
        return self.k / self.wheelbase  # rad² per radian turned on the spot (W = b)

    def pose_diagonal(self) -> list[float]:
        p = self.path_per_metre
        return [p, p, UNKNOWN, UNKNOWN, UNKNOWN, self.heading_per_radian]

    def twist_diagonal(self, window: float = WINDOW) -> list[float]:
        travel = self.wheel_rate * window  # m both wheels roll in one window
        v = self.k * travel / 4.0 / window**2
        w = self.k * travel / self.wheelbase**2 / window**2
        return [v, v, UNKNOWN, UNKNOWN, UNKNOWN, w]


@dataclass(frozen=True)
class Unmeasured:
    """Why the session cannot measure its odometry's noise: a sentence the exports' comments end on."""

    reason: str


NO_VALIDATION = (
    "the session has no validation (or cross-validation) and no fit that measures the odometry's noise"
)
FIT_SOURCE = "the increment residuals of the fit"
MODEL_SOURCE = "ml's model with slip (its maximum-likelihood slip over the identification)"


def _travel(data: SessionData, phase: Phase, params: Params) -> tuple[np.ndarray, np.ndarray]:
    """(times, cumulative metres both wheels have rolled) over one phase's encoder readings."""
    enc = data.encoders.window(phase.t0, phase.t1)
    k = 2.0 * math.pi / data.ticks_per_rev
    step = params.r_right * np.abs(np.diff(enc.right)) * k + params.r_left * np.abs(np.diff(enc.left)) * k
    return enc.t, np.concatenate(([0.0], np.cumsum(step)))


def _sigma_theta(results: dict[str, Any], method: str) -> float | None:
    methods = results.get("methods") or {}
    # The increment fit (paper) measures the camera noise apart from any slip; ml's trajectory
    # residuals take a slip's drift in as noise, so they come second.
    for m in ("paper", method, "ml"):
        entry = methods.get(m) or {}
        value = entry.get("sigma_theta", (entry.get("diagnostics") or {}).get("sigma_theta"))
        if value is not None:
            return float(value)
    return None


def _from_model(results: dict[str, Any]) -> float | None:
    """k as the model with slip estimated it (`noise.slip_m_per_sqrt_m`, squared), or None where ml
    kept the white-noise model (its 0 is then no measurement) or a hand-edited file says nonsense."""
    slip = modelled_slip(results.get("noise") or {})
    return slip**2 if slip is not None and slip < 1 else None


def _from_fit(results: dict[str, Any], data: SessionData, params: Params) -> float | None:
    paper = (results.get("methods") or {}).get("paper")
    if not paper:
        return None
    diag = paper.get("diagnostics") or {}
    n = diag.get("n_increments")
    ident = [p for p in data.phases if p.name != "validation" and not p.is_trajectory]
    travel = sum(float(_travel(data, p, params)[1][-1]) for p in ident)
    if not n or travel <= 0:
        return None
    b = params.wheelbase
    ks = [4.0 * n * float(diag.get("slip_xy") or 0.0) ** 2 / travel,
          b**2 * n * float(diag.get("slip_theta") or 0.0) ** 2 / travel]  # fmt: skip
    return max(ks)


def _from_validation(
    results: dict[str, Any], data: SessionData, params: Params, method: str
) -> tuple[float, float] | str:
    """(k, its 2-sigma detection limit) from the calibrated odometry's heading error on unseen data, or
    why there is none (a sentence)."""
    sigma = _sigma_theta(results, method)
    if data.has_phase("validation"):
        summary = (results.get("validation") or {}).get(method)
        phases = [data.phase("validation")]
        blocks = 1
    else:  # time-blocked cross-validation: each block is validated from its own start
        cv = results.get("cross_validation") or {}
        summary = cv.get(method)
        phases = [p for p in data.phases if p.name != "validation" and not p.is_trajectory]
        blocks = int(cv.get("blocks") or 0)
    if not summary or not phases or blocks <= 0:
        return NO_VALIDATION
    heading_rms = summary.get("heading_rms")
    if sigma is None or not isinstance(heading_rms, int | float) or not math.isfinite(heading_rms):
        noun = pose_source_noun(results)
        if not data.pose_source.heading:
            return (
                f"the {noun}'s poses have no heading, and the wheel slip is measured from the odometry's "
                "heading error beyond the heading noise, which cannot be measured from positions"
            )
        return f"no method measured the {noun}'s heading noise, beyond which the slip would show"
    mean_w, n = 0.0, 0
    for phase in phases:
        t, w = _travel(data, phase, params)
        pt, _, _, _ = data.select(phase).poses.ok()
        if t.size < 2 or pt.size == 0:
            continue
        mean_w += float(np.sum(np.interp(pt, t, w)))
        n += int(pt.size)
    if n == 0 or mean_w <= 0:
        return "the wheels did not roll while the validation's poses were recorded"
    mean_w /= n * blocks  # a block's travel counts from the block's start
    b = params.wheelbase
    excess = float(heading_rms) ** 2 - sigma**2
    limit = 2.0 * sigma**2 * math.sqrt(2.0 / n)
    return b**2 * excess / mean_w, b**2 * limit / mean_w


def odometry_noise(
    results: dict[str, Any], data: SessionData, method: str | None = None
) -> OdometryNoise | Unmeasured:
    """The wheel-slip noise for the estimate of `method` (the default one), or why it is unmeasurable."""
    name = method or results.get("default")
    entry = (results.get("methods") or {}).get(name or "")
    if not entry or "r_right" not in entry:
        return Unmeasured(f"there is no physical estimate {name!r} to measure the noise of")
    params = Params(float(entry["r_right"]), float(entry["r_left"]), float(entry["wheelbase"]))
    k_fit = _from_fit(results, data, params)
    val = _from_validation(results, data, params, str(name))
    ident = [p for p in data.phases if p.name != "validation"]
    seconds = sum(p.duration for p in ident)
    rolled = sum(float(_travel(data, p, params)[1][-1]) for p in ident)
    rate = rolled / seconds if seconds > 0 else 0.0
    noun = pose_source_noun(results)
    k_model = _from_model(results)
    if k_model is not None:
        k_val = None if isinstance(val, str) else max(val[0], 0.0)
        return OdometryNoise(k_model, True, MODEL_SOURCE, params.wheelbase, rate, k_fit, k_val)
    if isinstance(val, str):
        if k_fit:
            return OdometryNoise(k_fit, True, FIT_SOURCE, params.wheelbase, rate, k_fit)
        return Unmeasured(val)
    k_val = max(val[0], 0.0)
    candidates = [k for k in (k_fit, k_val) if k]
    if val[0] > val[1] or k_fit:
        k = max(candidates)
        source = f"the validation heading error beyond the {noun}'s noise" if k == k_val else FIT_SOURCE
        return OdometryNoise(k, True, source, params.wheelbase, rate, k_fit, k_val)
    return OdometryNoise(
        max(val[0], 0.0) + val[1],
        False,
        f"the validation heading error, which does not exceed the {noun}'s noise",
        params.wheelbase,
        rate,
        k_fit,
        k_val,
    )
