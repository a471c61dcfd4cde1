"""UMBmark (Borenstein & Feng, IEEE T-RA 1996): closed squares driven both ways, for comparison.

The robot drives a square of side L clockwise and counter-clockwise, n times
each; the return-position errors (where the camera sees it end, minus where
its own odometry with nominal parameters says it is, in the frame of the
start pose) have centres of gravity x_cw, x_ccw. Then (their eq. 6-13)

    alpha = (x_cw + x_ccw) / (-4 L)        turn error of each 90-degree turn (wheelbase)
    beta  = (x_cw - x_ccw) / (-4 L)        curvature error of each leg (diameter ratio)
    R = (L/2) / sin(beta/2),  E_d = (R + b/2)/(R - b/2),  E_b = (pi/2) / (pi/2 - alpha)

and the corrected parameters are r_L = 2/(E_d + 1) r_L0, r_R = 2/(1/E_d + 1) r_R0,
b = E_b b_0. (The frame here has x along the first leg and y to the left, for
which these signs were checked against a first-order derivation.)

By construction UMBmark keeps the mean radius at its nominal value: closed
squares carry no information about scale. Its wheelbase absorbs a scale
error of the radii, which keeps the heading right.

Borenstein's formulas are first order in the errors: on a 0.4 m square with
a 0.5 % diameter ratio they put E_b 0.13 % off when the wheelbase is right
(a 13 % error on the wheelbase correction for the parameters of
docs/background/estimation.md). So the values shown are the *exact* (iterated)
correction: (E_d, E_b) such that the recorded wheel angles of every run,
dead-reckoned with the corrected parameters, end where the camera saw the
robot end (the same two centre-of-gravity equations, solved by Newton's
method from Borenstein's values). Borenstein's first-order values are kept
beside them (`first_order`). UMBmark stays out of the exactness checks; it is
here so that the lab can compare with the method most textbooks teach.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from labtool.errors import NotIdentifiable
from labtool.estimation.methods.endpoints import RestPose, rest_pose
from labtool.estimation.preparation.wheels import WheelAngles
from labtool.estimation.result import Estimate
from labtool.estimation.stats import median
from labtool.kinematics.odometry import dead_reckon
from labtool.kinematics.params import Params
from labtool.session.data import Phase, SessionData

EXACT_ITERATIONS = 20


def square_phases(data: SessionData) -> dict[str, list[Phase]]:
    """Phases that drove a square, by direction."""
    out: dict[str, list[Phase]] = {"cw": [], "ccw": []}
    for p in data.phases:
        if p.name == "validation" or p.kind != "square":
            continue
        direction = p.path.get("direction")
        if direction in out:
            out[direction].append(p)
    return out


@dataclass
class _Run:
    """One square: its wheel angles from rest to rest, where the camera saw it end, laps."""

    direction: str
    phi_r: np.ndarray
    phi_l: np.ndarray
    end: np.ndarray  # camera end position in the start frame
    laps: float

    def end_x(self, params: Params) -> float:
        """x of the end of the run dead-reckoned with `params`, in the start frame, per lap."""
        x, _, _ = dead_reckon(theta_right=self.phi_r, theta_left=self.phi_l, params=params)
        return float(x[-1]) / self.laps


def _return_error(
    data: SessionData, wheels: WheelAngles, phase: Phase
) -> tuple[np.ndarray, float, RestPose, RestPose, _Run]:
    """(x, y) error of one run in its start frame per lap, the number of laps, the rest poses, the run."""
    start = rest_pose(data, wheels, phase.t0, "before")
    end = rest_pose(data, wheels, phase.t1, "after")
    inside = (wheels.t > start.t) & (wheels.t < end.t)
    phi_r = np.concatenate(([start.phi_r], wheels.right[inside], [end.phi_r]))
    phi_l = np.concatenate(([start.phi_l], wheels.left[inside], [end.phi_l]))
    x, y, th = dead_reckon(theta_right=phi_r, theta_left=phi_l, params=data.nominal)
    laps = max(1.0, round(abs(th[-1]) / (2 * math.pi)))
    c, s = math.cos(start.theta), math.sin(start.theta)
    dx, dy = end.x - start.x, end.y - start.y
    true_end = np.array([c * dx + s * dy, -s * dx + c * dy])
    run = _Run(str(phase.path.get("direction")), phi_r, phi_l, true_end, laps)
    return (true_end - np.array([x[-1], y[-1]])) / laps, laps, start, end, run


def _side(phase: Phase, data: SessionData, wheels: WheelAngles) -> float:
    side = phase.path.get("side")
    if isinstance(side, int | float) and side > 0:
        return float(side)
    w = wheels.window(phase.t0, phase.t1)
    d = 0.5 * (
        data.nominal.r_right * np.abs(np.diff(w.right)) + data.nominal.r_left * np.abs(np.diff(w.left))
    )
    straight = np.abs(np.diff(w.right) - np.diff(w.left)) < 0.2 * (np.abs(np.diff(w.right)) + 1e-12)
    return float(np.sum(d[straight]) / 4.0)


def _params(e_d: float, e_b: float, nominal: Params) -> np.ndarray:
    """(r_right, r_left, wheelbase) of a diameter ratio E_d and wheelbase factor E_b, mean radius kept."""
    return np.array(
        [
            nominal.r_right * 2.0 / (1.0 / e_d + 1.0),
            nominal.r_left * 2.0 / (e_d + 1.0),
            nominal.wheelbase * e_b,
        ]
    )


def corrected(x_cw: float, x_ccw: float, side: float, data: SessionData) -> tuple[np.ndarray, float, float]:
    """Borenstein & Feng's (first-order) E_d, E_b and the corrected (r_right, r_left, wheelbase)."""
    nominal = data.nominal
    alpha = (x_cw + x_ccw) / (-4.0 * side)
    beta = (x_cw - x_ccw) / (-4.0 * side)
    half_b_over_r = nominal.wheelbase * math.sin(0.5 * beta) / side  # (b/2)/R without dividing by beta
    e_d = (1.0 + half_b_over_r) / (1.0 - half_b_over_r)
    e_b = (0.5 * math.pi) / (0.5 * math.pi - alpha)
    return _params(e_d, e_b, nominal), e_d, e_b


def exact(
    runs: list[_Run], nominal: Params, e_d: float, e_b: float, shift: np.ndarray | None = None
) -> tuple[float, float]:
    """(E_d, E_b) whose parameters dead-reckon every run's mean end x to the camera's, by Newton's method.

    `shift` moves the camera's cw and ccw end x (for the covariance). Starts at Borenstein's values.
    """
    shift = np.zeros(2) if shift is None else shift
    e = np.array([e_d, e_b])

    def residual(v: np.ndarray) -> np.ndarray:
        p = Params.from_array(_params(float(v[0]), float(v[1]), nominal))
        out = []
        for k, direction in enumerate(("cw", "ccw")):
            mine = [r for r in runs if r.direction == direction]
            out.append(np.mean([r.end_x(p) - r.end[0] / r.laps for r in mine]) - shift[k])
        return np.array(out)

    for _ in range(EXACT_ITERATIONS):
        f = residual(e)
        J = np.empty((2, 2))
        for k in range(2):
            h = np.zeros(2)
            h[k] = 1e-6
            J[:, k] = (residual(e + h) - residual(e - h)) / 2e-6
        step = np.linalg.solve(J, -f)
        e = e + step
        if np.max(np.abs(step)) < 1e-12:
            break
    return float(e[0]), float(e[1])


def estimate(data: SessionData, wheels: WheelAngles, sigma_xy: float | None = None) -> Estimate:
    phases = square_phases(data)
    if not phases["cw"] or not phases["ccw"]:
        raise NotIdentifiable(
            "UMBmark needs closed squares driven both clockwise and counter-clockwise; "
            f"this session has {len(phases['cw'])} clockwise and {len(phases['ccw'])} counter-clockwise"
        )
    errors: dict[str, list[np.ndarray]] = {"cw": [], "ccw": []}
    runs: list[_Run] = []
    var_terms: dict[str, list[float]] = {"cw": [], "ccw": []}
    scatter: list[float] = []
    dof = 0
    sides = []
    for direction, plist in phases.items():
        for p in plist:
            err, laps, start, end, run = _return_error(data, wheels, p)
            errors[direction].append(err)
            runs.append(run)
            var_terms[direction].append((1.0 / start.n + 1.0 / end.n) / laps**2)
            for rp in (start, end):
                if rp.n > 1:
                    scatter.append(rp.ss_xy)
                    dof += 2 * (rp.n - 1)
            sides.append(_side(p, data, wheels))
    side = float(median(sides))
    if sigma_xy is None:
        sigma_xy = math.sqrt(sum(scatter) / dof) if dof else 0.002
    x_cw = float(np.mean([e[0] for e in errors["cw"]]))
    x_ccw = float(np.mean([e[0] for e in errors["ccw"]]))
    # Variance of each centre of gravity: camera noise at both ends, or the runs' scatter if larger.
    var = {}
    for direction in ("cw", "ccw"):
        xs = np.array([e[0] for e in errors[direction]])
        model = sigma_xy**2 * float(np.sum(var_terms[direction])) / len(xs) ** 2
        empirical = float(np.var(xs, ddof=1)) / len(xs) if len(xs) > 2 else 0.0
        var[direction] = max(model, empirical)
    first, fo_d, fo_b = corrected(x_cw, x_ccw, side, data)
    try:
        e_d, e_b = exact(runs, data.nominal, fo_d, fo_b)
        shown = "exact (iterated)"
    except np.linalg.LinAlgError:
        e_d, e_b, shown = fo_d, fo_b, "first order (the exact correction did not converge)"
    values = _params(e_d, e_b, data.nominal)
    # The camera's end x moves both centres of gravity: carry their variances through the correction.
    J = np.zeros((3, 2))
    h = 1e-6
    for k in range(2):
        d = np.zeros(2)
        d[k] = h
        if shown.startswith("exact"):
            up = _params(*exact(runs, data.nominal, e_d, e_b, d), data.nominal)
            dn = _params(*exact(runs, data.nominal, e_d, e_b, -d), data.nominal)
        else:
            up = corrected(x_cw + d[0], x_ccw + d[1], side, data)[0]
            dn = corrected(x_cw - d[0], x_ccw - d[1], side, data)[0]
        J[:, k] = (up - dn) / (2 * h)
    cov = J @ np.diag([var["cw"], var["ccw"]]) @ J.T
    params = Params.from_array(values)
    diagnostics = {
        "runs_cw": len(errors["cw"]),
        "runs_ccw": len(errors["ccw"]),
        "side": side,
        "x_cg_cw": x_cw,
        "x_cg_ccw": x_ccw,
        "y_cg_cw": float(np.mean([e[1] for e in errors["cw"]])),
        "y_cg_ccw": float(np.mean([e[1] for e in errors["ccw"]])),
        "note": "UMBmark keeps the mean wheel radius at its nominal value (squares carry no scale)",
        "correction": shown,
    }
    first_order = {
        "E_d": fo_d,
        "E_b": fo_b,
        **dict(zip(("r_right", "r_left", "wheelbase"), first.tolist(), strict=True)),
    }
    return Estimate("umbmark", params, cov, diagnostics, {"E_d": e_d, "E_b": e_b, "first_order": first_order})
