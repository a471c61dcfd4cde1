"""What a loaded session holds, as numpy arrays: where live capture, replay and imports meet.

The estimators, the validation and the app's views consume `SessionData` and
never know whether it came from a robot a second ago or from a folder recorded
last year.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from labtool.errors import SessionError
from labtool.kinematics.params import Params
from labtool.session.format import MANIFEST
from labtool.session.pose_source import PoseSource, pose_source
from labtool.session.wheel_noise import WheelNoise, wheel_noise

# --------------------------------------------------------------------------- data model


@dataclass(frozen=True)
class Phase:
    """A named interval of the session, with the path that was driven in it."""

    name: str
    t0: float
    t1: float
    path: dict[str, Any] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def kind(self) -> str:
        return str(self.path.get("kind", ""))

    @property
    def is_trajectory(self) -> bool:
        """An endpoint-session motion (paper Sect. 3.2): poses only before and after."""
        return self.name == "trajectory"

    @property
    def duration(self) -> float:
        return self.t1 - self.t0


@dataclass(frozen=True)
class EncoderData:
    """Encoder readings: continuous integer counts at host times (s)."""

    t: np.ndarray
    left: np.ndarray
    right: np.ndarray
    rtt: np.ndarray | None = None
    extra: dict[str, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.t.size)

    def window(self, t0: float, t1: float) -> EncoderData:
        keep = (self.t >= t0) & (self.t <= t1)
        return _masked(self, keep)


@dataclass(frozen=True)
class PoseData:
    """External pose measurements; x, y, theta are NaN where `status` is not 'ok'.

    `theta` is as recorded (any branch); use `ok()` for the unwrapped ok samples.
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    status: np.ndarray
    pixels: np.ndarray | None = None  # (N, 4): u_front, v_front, u_back, v_back
    extra: dict[str, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.t.size)

    @property
    def is_ok(self) -> np.ndarray:
        return self.status == "ok"

    def window(self, t0: float, t1: float) -> PoseData:
        keep = (self.t >= t0) & (self.t <= t1)
        return _masked(self, keep)

    def ok(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(t, x, y, theta) of the ok samples, theta unwrapped (DESIGN: unwrap before differencing)."""
        m = self.is_ok
        return self.t[m], self.x[m], self.y[m], np.unwrap(self.theta[m])


@dataclass(frozen=True)
class CommandData:
    t: np.ndarray
    left: np.ndarray
    right: np.ndarray

    def __len__(self) -> int:
        return int(self.t.size)

    def window(self, t0: float, t1: float) -> CommandData:
        keep = (self.t >= t0) & (self.t <= t1)
        return _masked(self, keep)


@dataclass(frozen=True)
class ImuData:
    """The robot's gyro (imu.csv): the yaw rate about the floor's up axis (rad/s) at each `t`, and the
    yaw (rad, any branch) where the IMU's own filter gave one (NaN elsewhere; None: no yaw column).

    A heading reference without a camera: the paper's step 1 needs heading increments only.
    """

    t: np.ndarray
    yaw_rate: np.ndarray
    yaw: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.t.size)

    def window(self, t0: float, t1: float) -> ImuData:
        keep = (self.t >= t0) & (self.t <= t1)
        return _masked(self, keep)


# rad/s: beyond it no robot turns; a sample past it is a glitch (or a log in deg/s, which the importers
# refuse by the 99th percentile). The session reader and every importer drop such samples alike.
MAX_RATE = 4 * math.tau


@dataclass(frozen=True)
class Distance:
    """A tape-measured straight run: between t0 and t1 (session s) the robot, at rest at both ends,
    drove a straight line of `metres`, measured to `std` (m). The one metric length a gyro lacks."""

    t0: float
    t1: float
    metres: float
    std: float
    source: str = "session"  # "session" (session.json) or "option" (--distance on the command line)

    def record(self) -> dict[str, float]:
        """As session.json keeps it (docs/session-format.md, `distances`)."""
        return {"t0": self.t0, "t1": self.t1, "metres": self.metres, "std": self.std}


def _masked(data: Any, keep: np.ndarray) -> Any:
    changes: dict[str, Any] = {}
    for name, value in vars(data).items():
        if isinstance(value, np.ndarray):
            changes[name] = value[keep]
        elif isinstance(value, dict):
            changes[name] = {k: v[keep] for k, v in value.items()}
    return replace(data, **changes)


@dataclass(frozen=True)
class SessionData:
    """Everything a session holds, as numpy arrays: what estimators, validation and the TUI consume."""

    folder: Path | None
    manifest: dict[str, Any]
    id: str
    status: str
    ticks_per_rev: float  # encoder counts per wheel revolution; a real number (a gearbox of 43.7:1)
    nominal: Params
    phases: tuple[Phase, ...]
    encoders: EncoderData
    poses: PoseData
    commands: CommandData | None = None
    events: tuple[dict[str, Any], ...] = ()
    camera: dict[str, Any] | None = None
    frames: np.ndarray | None = None  # (N, 2): frame index, t
    warnings: tuple[str, ...] = ()
    imu: ImuData | None = None  # imu.csv, when the session has one
    distances: tuple[Distance, ...] = ()  # tape-measured straight runs (session.json, --distance)

    @property
    def phase_names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.phases)

    @property
    def truth(self) -> Params | None:
        """The simulator's true parameters, for sessions made by a simulator."""
        true = (self.manifest.get("simulation") or {}).get("true")
        if not isinstance(true, dict):
            return None
        try:
            return Params.from_dict(true, where=f"{MANIFEST} simulation.true")
        except Exception:
            return None

    @property
    def pose_source(self) -> PoseSource:
        """What recorded poses.csv (a camera where the manifest does not say); positions only where
        the stream has no heading at all."""
        src = pose_source(self.manifest)
        ok = self.poses.is_ok
        if src.heading and ok.any() and not np.isfinite(self.poses.theta[ok]).any():
            return PoseSource(src.kind, heading=False)
        return src

    @property
    def wheel_noise(self) -> WheelNoise:
        """What the wheel angles carry besides the truth: the counts' rounding, an integration's walk,
        and the wheels averaged per side (`labtool.session.wheel_noise`)."""
        return wheel_noise(self.manifest)

    @property
    def duration(self) -> float:
        if not self.phases:
            return 0.0
        return self.phases[-1].t1 - self.phases[0].t0

    def has_phase(self, name: str) -> bool:
        return any(p.name == name for p in self.phases)

    def phase(self, name: str) -> Phase:
        for p in self.phases:
            if p.name == name:
                return p
        raise SessionError(
            f"session {self.id} has no '{name}' phase (it has: {', '.join(self.phase_names) or 'none'})"
        )

    def phases_named(self, name: str) -> tuple[Phase, ...]:
        return tuple(p for p in self.phases if p.name == name)

    def select(self, phase: Phase | str) -> SessionData:
        """The same session restricted to one phase: its streams cut to [t0, t1]."""
        p = self.phase(phase) if isinstance(phase, str) else phase
        return replace(
            self,
            phases=(p,),
            encoders=self.encoders.window(p.t0, p.t1),
            poses=self.poses.window(p.t0, p.t1),
            commands=None if self.commands is None else self.commands.window(p.t0, p.t1),
            events=tuple(e for e in self.events if p.t0 <= float(e.get("t", p.t0)) <= p.t1),
            imu=None if self.imu is None else self.imu.window(p.t0, p.t1),
            distances=tuple(d for d in self.distances if p.t0 <= d.t0 and d.t1 <= p.t1),
        )
