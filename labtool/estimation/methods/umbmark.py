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
error of the radii, which keeps the heading right. It is also a first-order
method, so it is excluded from the exactness checks; it is here so that the
lab can compare with the method most textbooks teach.
"""

from __future__ import annotations

import math

import numpy as np

from labtool.errors import NotIdentifiable
from labtool.estimation.methods.endpoints import RestPose, rest_pose
from labtool.estimation.result import Estimate
from labtool.estimation.tracks import WheelAngles
from labtool.kinematics.odometry import dead_reckon
from labtool.kinematics.params import Params
from labtool.session.data import Phase, SessionData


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


def _return_error(
    data: SessionData, wheels: WheelAngles, phase: Phase
) -> tuple[np.ndarray, float, RestPose, RestPose]:
    """(x, y) error of one run in its start frame per lap, and the number of laps."""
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
    return (true_end - np.array([x[-1], y[-1]])) / laps, laps, start, end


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


def corrected(x_cw: float, x_ccw: float, side: float, data: SessionData) -> tuple[np.ndarray, float, float]:
    """Borenstein & Feng's E_d, E_b and the corrected (r_right, r_left, wheelbase)."""
    nominal = data.nominal
    alpha = (x_cw + x_ccw) / (-4.0 * side)
    beta = (x_cw - x_ccw) / (-4.0 * side)
    half_b_over_r = nominal.wheelbase * math.sin(0.5 * beta) / side  # (b/2)/R without dividing by beta
    e_d = (1.0 + half_b_over_r) / (1.0 - half_b_over_r)
    e_b = (0.5 * math.pi) / (0.5 * math.pi - alpha)
    values = np.array(
        [
            nominal.r_right * 2.0 / (1.0 / e_d + 1.0),
            nominal.r_left * 2.0 / (e_d + 1.0),
            nominal.wheelbase * e_b,
        ]
    )
    return values, e_d, e_b


def estimate(data: SessionData, wheels: WheelAngles, sigma_xy: float | None = None) -> Estimate:
    phases = square_phases(data)
    if not phases["cw"] or not phases["ccw"]:
        raise NotIdentifiable(
            "UMBmark needs closed squares driven both clockwise and counter-clockwise; "
            f"this session has {len(phases['cw'])} clockwise and {len(phases['ccw'])} counter-clockwise"
        )
    errors: dict[str, list[np.ndarray]] = {"cw": [], "ccw": []}
    var_terms: dict[str, list[float]] = {"cw": [], "ccw": []}
    scatter: list[float] = []
    dof = 0
    sides = []
    for direction, plist in phases.items():
        for p in plist:
            err, laps, start, end = _return_error(data, wheels, p)
            errors[direction].append(err)
            var_terms[direction].append((1.0 / start.n + 1.0 / end.n) / laps**2)
            for rp in (start, end):
                if rp.n > 1:
                    scatter.append(rp.ss_xy)
                    dof += 2 * (rp.n - 1)
            sides.append(_side(p, data, wheels))
    side = float(np.median(sides))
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
    values, e_d, e_b = corrected(x_cw, x_ccw, side, data)
    J = np.zeros((3, 2))
    h = 1e-7
    for k in range(2):
        up = corrected(x_cw + h * (k == 0), x_ccw + h * (k == 1), side, data)[0]
        dn = corrected(x_cw - h * (k == 0), x_ccw - h * (k == 1), side, data)[0]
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
    }
    return Estimate("umbmark", params, cov, diagnostics, {"E_d": e_d, "E_b": e_b})
