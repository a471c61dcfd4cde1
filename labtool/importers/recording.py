"""A recording from another tool in labtool's terms, and writing it as a session folder.

An importer reads a foreign file into a `Recording`: integer encoder counts and planar poses,
each stamped in integer nanoseconds of one clock. What follows is the same for every format
and lives here: wheel angles become counts, the span where wheels and poses overlap is found,
it is cut into phases (the last seconds for validation, a split time, or one `trajectory` phase
per motion between two rests for an endpoint session, paper Sect. 3.2), and the folder is
written through the session `Writer`, so that it is an ordinary session (docs/session-format.md).

Nothing is decided about the data that the user cannot see: where the counts came from, which
stamps were used and which poses were rejected go into the manifest under `source`.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from labtool.errors import BadInput
from labtool.kinematics.odometry import wheel_angles
from labtool.kinematics.params import Params
from labtool.session.distances import check_runs
from labtool.session.pose_source import PoseSource
from labtool.session.wheel_noise import ROUNDED_ONCE, summed_rounding
from labtool.session.writer import Writer

# Counts per revolution for wheel angles that come as real numbers (ROS JointState positions, in
# radians) from an encoder whose resolution is unknown: a quantum of 6.0e-6 rad (the rounding
# adds at most 3.0e-6 rad, 1/3500 of the step of a 600-count Khepera encoder), so the rounding is
# negligible beside any real encoder. The session reader takes integer ticks per revolution.
HIGH_RESOLUTION_TICKS = 2**20

# A wheel angle (rad) that still counts as "not moving" in an endpoint session, and the shortest rest.
REST_ANGLE = 0.005
MIN_REST = 0.5

NS = 1_000_000_000


@dataclass(frozen=True)
class WheelSeries:
    """Encoder counts at stamps (int64 ns), in time order."""

    t_ns: np.ndarray
    left: np.ndarray
    right: np.ndarray

    def __len__(self) -> int:
        return int(self.t_ns.size)


@dataclass(frozen=True)
class PoseSeries:
    """Planar poses at stamps (int64 ns), in time order; x, y, theta are NaN unless status is ok."""

    t_ns: np.ndarray
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    status: np.ndarray

    def __len__(self) -> int:
        return int(self.t_ns.size)

    @property
    def ok(self) -> np.ndarray:
        return self.status == "ok"


@dataclass(frozen=True)
class ImuSeries:
    """The robot's gyro: the yaw rate (rad/s) at stamps (int64 ns), and the yaw (rad; NaN where the IMU
    gave none) or None when it gave none at all."""

    t_ns: np.ndarray
    yaw_rate: np.ndarray
    yaw: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.t_ns.size)


@dataclass(frozen=True)
class Recording:
    """What an importer read: wheels and poses on one clock, and what they came from."""

    wheels: WheelSeries
    poses: PoseSeries
    ticks_per_rev: int
    wheel_source: str  # e.g. "/joint_states": names the wheels in messages
    pose_source: str
    notes: dict[str, Any] = field(default_factory=dict)  # recorded in the manifest under `source`
    imu: ImuSeries | None = None  # the robot's gyro, a heading reference without a camera


@dataclass(frozen=True)
class RobotDescription:
    """The robot as the user described it: model, nominal parameters, encoder resolution if known."""

    model: str
    nominal: Params
    ticks_per_rev: int | None = None
    source: str = ""  # where the nominal values came from, for the manifest
    extra: dict[str, Any] = field(default_factory=dict)  # more manifest `robot` keys


@dataclass(frozen=True)
class PhaseRequest:
    """How to cut the recording into phases; at most one of validation_last and split."""

    validation_last: float | None = None  # s at the end for validation
    split: float | None = None  # session s where validation begins
    trajectory_at_rest: bool = False


@dataclass(frozen=True)
class PlannedPhase:
    name: str
    t0: float  # session seconds
    t1: float
    path: dict[str, Any]


@dataclass(frozen=True)
class ImportResult:
    folder: Path
    phases: tuple[PlannedPhase, ...]
    encoder_rows: int
    poses_ok: int
    poses_other: int
    ticks_per_rev: int
    span: tuple[float, float]  # session seconds where wheels and poses overlap


# --------------------------------------------------------------------------- wheel angles to counts


def counts_from_angles(
    left: np.ndarray, right: np.ndarray, known_ticks: int | None
) -> tuple[np.ndarray, np.ndarray, int, str]:
    """Integer counts for wheel angles in radians: (left, right, ticks_per_rev, why that resolution).

    Angles that an encoder of `known_ticks` counts produced are exact multiples of its step, and
    that resolution gives back the robot's own counts; otherwise the angles are rounded to
    HIGH_RESOLUTION_TICKS, fine enough to change nothing an estimate can see.
    """
    angles = np.concatenate([left, right])
    if known_ticks:
        scaled = angles * (known_ticks / (2.0 * math.pi))
        if np.all(np.abs(scaled - np.round(scaled)) < 1e-6):
            note = f"the wheel angles are whole steps of a {known_ticks}-count encoder: its counts, exactly"
            return _round(left, known_ticks), _round(right, known_ticks), known_ticks, note
    ticks = HIGH_RESOLUTION_TICKS
    note = (
        f"the wheel angles (rad) rounded to {ticks} counts per revolution (a step of "
        f"{2 * math.pi / ticks:.1e} rad)"
        + (f"; they are not whole steps of the profile's {known_ticks}-count encoder" if known_ticks else "")
    )
    return _round(left, ticks), _round(right, ticks), ticks, note


def averaged_wheels(left: int, right: int, summed: bool) -> dict[str, Any]:
    """The manifest's `source.wheels` keys for sides that are the means of `left` and `right` wheels
    (none for one wheel a side): `wheels_per_side`, `averaged` (a sentence) and
    `rounding_variance_counts2`, the variance of a stored count's rounding. Counts `summed` (each
    wheel's whole counts, added) carry every wheel's rounding, k²/(12 n) stored counts² for n wheels
    scaled to k = lcm(left, right) (`summed_rounding`); a mean angle rounded once (to
    HIGH_RESOLUTION_TICKS) carries one (`labtool.session.wheel_noise`)."""
    if max(left, right) == 1:
        return {}
    rounding = summed_rounding(left, right) if summed else ROUNDED_ONCE
    return {
        "wheels_per_side": [left, right],
        "averaged": (
            f"each side's wheel is the mean of its {left} (left) and {right} (right) wheels: the radii are "
            "the side's mean and the wheelbase is the effective one (skid-steer), not the track"
        ),
        "rounding_variance_counts2": rounding._asdict(),
    }


def _round(angles: np.ndarray, ticks: int) -> np.ndarray:
    return np.round(angles * (ticks / (2.0 * math.pi))).astype(np.int64)


# --------------------------------------------------------------------------- spans and phases


def _seconds(t_ns: np.ndarray | int, origin_ns: int) -> Any:
    return (np.asarray(t_ns, dtype=np.int64) - origin_ns) / NS


CLOCK_HINT = "record both at once, or put them on one clock"


def overlap(rec: Recording, origin_ns: int, clock_hint: str = CLOCK_HINT) -> tuple[float, float]:
    """The session seconds where wheel readings and ok poses overlap; BadInput when they do not,
    ending with `clock_hint`: what the importer's own options offer for two clocks.

    A recording with a gyro and no poses (the onboard procedure, docs/onboard.md) overlaps the
    wheels with the gyro instead."""
    ok_t = rec.poses.t_ns[rec.poses.ok]
    what = "poses"
    if not len(rec.poses) and rec.imu is not None:
        ok_t, what = rec.imu.t_ns, "gyro"
    if ok_t.size < 2 and what == "gyro":
        raise BadInput(
            f"the gyro holds {ok_t.size} usable sample(s); a calibration without poses needs its yaw rate "
            "throughout the motion (check the --imu topic or columns)"
        )
    if ok_t.size < 2:
        held = "gyro sample(s)" if what == "gyro" else "usable pose(s)"
        raise BadInput(
            f"{rec.pose_source} holds {ok_t.size} {held}; a calibration needs the robot's {what} "
            "throughout the motion (check the topic or the frames)"
        )
    if len(rec.wheels) < 2:
        raise BadInput(
            f"{rec.wheel_source} holds {len(rec.wheels)} wheel reading(s); it needs a stream of them"
        )
    w0, w1 = int(rec.wheels.t_ns[0]), int(rec.wheels.t_ns[-1])
    p0, p1 = int(ok_t[0]), int(ok_t[-1])
    t0, t1 = max(w0, p0), min(w1, p1)
    inside = int(np.count_nonzero((rec.wheels.t_ns >= t0) & (rec.wheels.t_ns <= t1)))
    if t1 <= t0 or inside < 2:
        raise BadInput(
            f"the wheels ({rec.wheel_source}, {_span(w0, w1, origin_ns)}) and the {what} ({rec.pose_source}, "
            f"{_span(p0, p1, origin_ns)}) do not overlap in time; {clock_hint}"
        )
    return float(_seconds(t0, origin_ns)), float(_seconds(t1, origin_ns))


def _span(a_ns: int, b_ns: int, origin_ns: int) -> str:
    return f"{_seconds(a_ns, origin_ns):.1f} s to {_seconds(b_ns, origin_ns):.1f} s"


def plan_phases(
    rec: Recording, origin_ns: int, span: tuple[float, float], request: PhaseRequest
) -> list[PlannedPhase]:
    """Identification (or trajectory phases) and validation over the overlap `span`."""
    t0, t1 = span
    start_val = None
    if request.validation_last is not None:
        if not 0 < request.validation_last < t1 - t0:
            raise BadInput(
                f"--validation-last {request.validation_last:g} must be positive and shorter than the "
                f"{t1 - t0:.1f} s in which wheels and poses overlap"
            )
        start_val = round(t1 - request.validation_last, 6)  # session times are kept to the microsecond
    elif request.split is not None:
        if not t0 < request.split < t1:
            raise BadInput(
                f"--split {request.split:g} lies outside the data: wheels and poses overlap from "
                f"{t0:.1f} s to {t1:.1f} s (session seconds, from the first message imported)"
            )
        start_val = round(request.split, 6)
    end_ident = t1 if start_val is None else start_val
    source = {"kind": "recorded", "source": rec.pose_source}
    if request.trajectory_at_rest:
        phases = rest_phases(rec, origin_ns, (t0, end_ident))
    else:
        phases = [PlannedPhase("identification", t0, end_ident, source)]
    if start_val is not None:
        phases.append(PlannedPhase("validation", start_val, t1, source))
    return phases


def rest_phases(rec: Recording, origin_ns: int, span: tuple[float, float]) -> list[PlannedPhase]:
    """One `trajectory` phase per motion between two rests (both wheels still for MIN_REST seconds).

    A phase runs from the last reading of one rest to the first reading of the next, so that it
    holds the whole motion and the wheel angles at its ends are those at rest.
    """
    w = rec.wheels
    t = _seconds(w.t_ns, origin_ns)
    keep = (t >= span[0]) & (t <= span[1])
    t, left, right = t[keep], w.left[keep], w.right[keep]
    tol = max(1, math.ceil(REST_ANGLE * rec.ticks_per_rev / (2.0 * math.pi)))
    rests = _rests(t, left, right, tol)
    phases = []
    for (_, end_a), (start_b, _) in itertools.pairwise(rests):
        phases.append(
            PlannedPhase(
                "trajectory", float(t[end_a]), float(t[start_b]), {"kind": "recorded", "between": "rests"}
            )
        )
    if not phases:
        raise BadInput(
            f"--trajectory-at-rest found {len(rests)} rest(s) in {rec.wheel_source} and no motion "
            "between two of them; an endpoint session needs the wheels still (within "
            f"{math.degrees(REST_ANGLE):.1f}°) for {MIN_REST:g} s before and after each motion"
        )
    return phases


def _rests(t: np.ndarray, left: np.ndarray, right: np.ndarray, tol: int) -> list[tuple[int, int]]:
    """(first, last) reading indices of each stretch in which neither wheel moves more than `tol` counts."""
    if t.size < 2:
        return []
    half = 0.5 * MIN_REST
    # A reading is at rest when neither wheel moved over the MIN_REST seconds around it.
    moved = np.zeros(t.size, dtype=bool)
    for c in (left.astype(float), right.astype(float)):
        ahead = np.interp(np.minimum(t + half, t[-1]), t, c)
        behind = np.interp(np.maximum(t - half, t[0]), t, c)
        moved |= np.abs(ahead - behind) > tol
    inside = (t - half >= t[0]) & (t + half <= t[-1])
    still = ~moved & inside
    edges = np.flatnonzero(np.diff(np.concatenate(([0], still.astype(np.int8), [0]))))
    out = []
    for a, b in zip(edges[::2], edges[1::2] - 1, strict=True):
        # Widen the core to every reading that holds the rest's counts (the robot stood still there
        # too): exactly them for a clean encoder, within the core's own dither for one that dithers.
        core_l, core_r = left[a : b + 1], right[a : b + 1]
        ref_l, ref_r = np.median(core_l), np.median(core_r)
        spread_l = max(ref_l - core_l.min(), core_l.max() - ref_l)
        spread_r = max(ref_r - core_r.min(), core_r.max() - ref_r)
        at_rest = (np.abs(left - ref_l) <= spread_l) & (np.abs(right - ref_r) <= spread_r)
        while a > 0 and at_rest[a - 1]:
            a -= 1
        while b < t.size - 1 and at_rest[b + 1]:
            b += 1
        if out and a <= out[-1][1]:  # two cores of one rest
            out[-1] = (out[-1][0], b)
        else:
            out.append((int(a), int(b)))
    return out


# --------------------------------------------------------------------------- writing


def write_session(
    out: Path,
    rec: Recording,
    robot: RobotDescription,
    request: PhaseRequest,
    source: dict[str, Any],
    pose_kind: str = "camera",
    distances: tuple[Any, ...] = (),
    clock_hint: str = CLOCK_HINT,
) -> ImportResult:
    """Write `rec` as a complete session in the new folder `out`; t = 0 at the first message imported.
    `pose_kind` is what made the poses (docs/session-format.md `pose_source`); poses without any
    heading (an orientation never set, a log without a yaw column) are a positions-only source.
    `distances` (`labtool.session.data.Distance`, session seconds) go into session.json.
    `clock_hint` ends the sentence when wheels and poses do not overlap (`overlap`)."""
    origin_ns = int(min(rec.wheels.t_ns[0], rec.poses.t_ns[0])) if len(rec.poses) else int(rec.wheels.t_ns[0])
    if rec.imu is not None and len(rec.imu):
        origin_ns = min(origin_ns, int(rec.imu.t_ns[0]))
    span = overlap(rec, origin_ns, clock_hint)
    phases = plan_phases(rec, origin_ns, span, request)
    robot_json = {
        "model": robot.model,
        "ticks_per_rev": rec.ticks_per_rev,
        "nominal": robot.nominal.as_dict(),
        **robot.extra,
    }
    poses_theta = rec.poses.theta[rec.poses.ok]
    manifest = {
        "software": {"name": "labtool", "component": "import"},
        "source": {
            **source,
            "nominal_from": robot.source,
            "clock_origin_ns": origin_ns,
            **rec.notes,
        },
        # A recording without poses (wheels and a gyro) has no heading to lack.
        "pose_source": PoseSource(
            pose_kind, heading=not poses_theta.size or bool(np.isfinite(poses_theta).any())
        ).record(),
    }
    created = datetime.fromtimestamp(origin_ns / NS, UTC)
    wheels, poses = rec.wheels, rec.poses
    t_enc = _seconds(wheels.t_ns, origin_ns).tolist()
    t_pose = _seconds(poses.t_ns, origin_ns).tolist()
    if distances:  # checked before anything is written, as the estimate will check them
        check_runs(
            np.asarray(t_enc),
            wheel_angles(wheels.right, rec.ticks_per_rev),
            wheel_angles(wheels.left, rec.ticks_per_rev),
            [(f"--distance {d.t0:g},{d.t1:g},{d.metres:g}", d) for d in distances],
            robot.nominal,
        )
        manifest["distances"] = [d.record() for d in distances]
    imu = rec.imu
    with Writer(
        out,
        robot=robot_json,
        created=created,
        manifest=manifest,
        encoder_rtt=False,
        camera_poses=len(poses) > 0,
        imu_yaw=imu is not None and imu.yaw is not None,
    ) as writer:
        writer.encoders(t_enc, wheels.left.tolist(), wheels.right.tolist())
        writer.poses(t_pose, poses.x.tolist(), poses.y.tolist(), poses.theta.tolist(), poses.status.tolist())
        if imu is not None:
            writer.imu(
                _seconds(imu.t_ns, origin_ns).tolist(),
                imu.yaw_rate.tolist(),
                None if imu.yaw is None else imu.yaw.tolist(),
            )
        for phase in phases:
            writer.begin_phase(phase.name, phase.t0, phase.path)
            writer.end_phase(phase.t1)
        writer.finish("complete")
    ok = int(np.count_nonzero(poses.ok))
    return ImportResult(
        folder=out,
        phases=tuple(phases),
        encoder_rows=len(wheels),
        poses_ok=ok,
        poses_other=len(poses) - ok,
        ticks_per_rev=rec.ticks_per_rev,
        span=span,
    )
