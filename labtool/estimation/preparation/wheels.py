"""Stage 2 of the preparation: continuous wheel angles (rad) at the encoder times.

From the counts the encoder screen (stage 1) kept, or, for a session that
records wheel speeds (paper Sect. 3.3), from the speeds integrated with the
trapezoid rule. Computed once per session: every phase and every method reads
the same angles, and the glitches found travel with them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from labtool.estimation.preparation.encoders import DEFAULT_MAX_GAP, EncoderScreen, Glitch, screen_encoders
from labtool.kinematics.odometry import wheel_angles
from labtool.session.data import EncoderData
from labtool.session.wheel_noise import WheelNoise

# Columns with wheel speeds (encoder ticks per second) for sessions that carry velocities (Sect. 3.3).
SPEED_COLUMNS = ("speed_left", "speed_right")


@dataclass(frozen=True)
class WheelAngles:
    """Continuous wheel angles (rad) at encoder times, from counts or from integrated speeds."""

    t: np.ndarray
    right: np.ndarray
    left: np.ndarray
    source: str  # "counts" or "speeds"
    breaks: np.ndarray | None = None  # per reading: the interval to the next one must not be bridged
    glitches: tuple[Glitch, ...] = ()  # encoder glitches found (and left out) in the readings
    tick: float = 0.0  # rad: one count of the counters (0 for integrated speeds, which have none)
    # The counts' rounding and an import's integration walk (the manifest's; none for the speeds,
    # integrated here from the session's own columns).
    noise: WheelNoise = field(default_factory=WheelNoise)

    def window(self, t0: float, t1: float) -> WheelAngles:
        keep = (self.t >= t0) & (self.t <= t1)
        breaks = None if self.breaks is None else self.breaks[keep]
        glitches = tuple(g for g in self.glitches if t0 <= g.t <= t1)
        return WheelAngles(
            self.t[keep],
            self.right[keep],
            self.left[keep],
            self.source,
            breaks,
            glitches,
            self.tick,
            self.noise,
        )

    @property
    def moves(self) -> bool:
        """Whether the wheels turned at all (a velocity-only session may carry constant counts)."""
        return bool(self.t.size > 1 and (np.ptp(self.right) > 0 or np.ptp(self.left) > 0))


def angles_from_counts(
    encoders: EncoderData,
    ticks_per_rev: float,
    screen: EncoderScreen | None = None,
    noise: WheelNoise | None = None,
) -> WheelAngles:
    """Wheel angles from the counts, encoder glitches left out (`screen`: stage 1's verdict, found here
    when not given); `noise` is what the session's manifest says the counts carry
    (`SessionData.wheel_noise`; one rounding a reading when not given)."""
    screen = screen or screen_encoders(encoders.t, encoders.left, encoders.right)
    keep = screen.keep
    return WheelAngles(
        encoders.t[keep],
        wheel_angles(encoders.right[keep], ticks_per_rev),
        wheel_angles(encoders.left[keep], ticks_per_rev),
        "counts",
        screen.breaks if screen.glitches else None,
        screen.glitches,
        2.0 * math.pi / ticks_per_rev,
        noise or WheelNoise(),
    )


def has_speeds(encoders: EncoderData) -> bool:
    return all(c in encoders.extra for c in SPEED_COLUMNS)


def angles_from_speeds(
    encoders: EncoderData, ticks_per_rev: float, max_gap: float = DEFAULT_MAX_GAP
) -> WheelAngles:
    """Wheel speeds (ticks/s) integrated to angles with the trapezoid rule (paper Sect. 3.3).

    Across an encoder gap the integral is unknown; the integration goes on with
    zero travel and the gap itself is masked later by the track builder, so no
    estimator ever uses an angle difference that spans it.
    """
    t = encoders.t
    k = 2.0 * math.pi / ticks_per_rev
    out = []
    for column in ("speed_right", "speed_left"):
        w = np.nan_to_num(np.asarray(encoders.extra[column], dtype=float)) * k
        dt = np.diff(t)
        inc = 0.5 * (w[1:] + w[:-1]) * dt
        inc[dt > max_gap] = 0.0
        out.append(np.concatenate(([0.0], np.cumsum(inc))))
    return WheelAngles(t, out[0], out[1], "speeds")
