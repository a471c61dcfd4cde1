"""What the experiment engine needs from a robot, and the failures a robot link reports.

The engine is written against `Robot`, not against the Khepera II, so another
differential-drive robot is added by writing one class with these methods. The
units are the robot's own at this boundary (speed command units, encoder
pulses) because that is what the wire carries and what a session records; the
two conversion factors the engine needs to reach SI units travel with the robot.

Errors: every failure of the link is a `RobotLinkError` whose message is a
sentence for the operator (what happened, on which port, what to check). They
live here because drivers cannot import labtool; labtool maps them to its exit
codes at the edge (`device_error` in labtool/errors.py).
"""

from __future__ import annotations

from typing import NamedTuple, Protocol, runtime_checkable


class EncoderReading(NamedTuple):
    """One encoder sample.

    `t` is the host-clock midpoint of request and reply (s) -- the best estimate
    of when the robot latched the counters without knowing its processing time;
    `rtt` (s) bounds that estimate's error. Counts are continuous integers:
    the driver has already unwrapped the robot's 32-bit roll-over.
    """

    t: float
    left: int
    right: int
    rtt: float


@runtime_checkable
class Robot(Protocol):
    """A differential-drive robot as the experiment engine drives it.

    Attributes:
        ticks_per_rev: encoder pulses per wheel revolution, so that
            wheel angle = counts * 2*pi / ticks_per_rev.
        speed_unit: wheel angular speed, rad/s, of one unit of `set_speed`.
        max_speed: the largest |unit| `set_speed` accepts.
    """

    ticks_per_rev: float  # any positive number (a gearbox gives 2796.8)
    speed_unit: float
    max_speed: int

    def version(self) -> str:
        """Identity and firmware version, for the session manifest."""
        ...

    def set_speed(self, left: float, right: float) -> tuple[int, int]:
        """Command wheel speeds in robot units; returns the integer units actually sent."""
        ...

    def stop(self) -> None:
        """Command zero speed (retried: the robot must not be left moving)."""
        ...

    def read_encoders(self) -> EncoderReading:
        """Sample both encoder counters."""
        ...

    def reset_counters(self) -> None:
        """Zero both counters; the next reading starts from 0."""
        ...

    def close(self) -> None:
        """Stop the robot (best effort) and release the port. Safe to call twice."""
        ...


@runtime_checkable
class PositionControl(Protocol):
    """A robot that can drive its wheels to absolute counter targets (Khepera II: C and J).

    The experiment engine's bounded-horizon mode needs it: targets a short
    horizon ahead mean a robot whose host died stops by itself.
    """

    def set_position_targets(self, left: int, right: int) -> None:
        """Absolute targets in the unwrapped count frame of `read_encoders`."""
        ...

    def set_profile(
        self,
        max_speed: int,
        acceleration: int,
        max_speed_right: int | None = None,
        acceleration_right: int | None = None,
    ) -> None:
        """Speed (robot units) and acceleration with which the targets are approached."""
        ...


# --------------------------------------------------------------------------- errors


class RobotLinkError(Exception):
    """Base of every robot-link failure; str() is one sentence for the operator."""


class RobotPortError(RobotLinkError):
    """The port could not be opened (absent, no permission, used by another program)."""


class RobotTimeout(RobotLinkError):
    """No reply within the deadline, after every retry."""


class RobotGarbled(RobotLinkError):
    """Replies arrived but were unreadable or out of step, after every retry."""


class RobotRejected(RobotLinkError):
    """The robot kept refusing a command (`Command not found` or a `z,` error)."""


class RobotDisconnected(RobotLinkError):
    """The port went away during the run and did not come back."""


class RobotReset(RobotLinkError):
    """The robot restarted during the run: its counters were zeroed and its motors stopped."""
