"""The robot's odometric parameters and the forms the paper uses for them.

Everything downstream works with `Params` (wheel radii and wheelbase, metres).
The estimators produce the paper's intermediate forms -- alpha_R = rR/b and
alpha_L = -rL/b (eq. 3), or the unconstrained 4-parameter C matrix of Antonelli,
Chiaverini & Fusco 2005 -- and convert back here, in one place, so the sign
convention (alpha_L negative, y toward the left wheel) is written down once.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from decimal import Decimal

import numpy as np

from labtool.errors import BadInput

PARAM_NAMES = ("r_right", "r_left", "wheelbase")
UNITS = {"m": 1, "cm": 100, "mm": 1000, "um": 1_000_000, "µm": 1_000_000}  # how many make a metre
UNIT_NAMES = {"m": "metres", "cm": "centimetres", "mm": "millimetres", "um": "micrometres"}
_LENGTH = re.compile(r"^([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*([a-zµ]*)$")


def _length(text: str) -> float | None:
    """'7.95mm' -> 0.00795, '0.00795' -> 0.00795 (metres); None when it is not a length."""
    match = _LENGTH.match(text.strip())
    if match is None or match.group(2) not in ("", *UNITS):
        return None
    # In decimal: 8.03 mm is the float nearest 0.00803 m, as if it had been typed in metres.
    return float(Decimal(match.group(1)) / UNITS[match.group(2) or "m"])


def _with_unit(params: Params, unit: str) -> str:
    """The values as the user typed them, with `unit` written after each (the metres read as `unit`)."""
    return ",".join(f"{v:g}{unit}" for v in params.as_array())


@dataclass(frozen=True)
class Params:
    """Physical odometric parameters: right and left wheel radius, wheelbase (m)."""

    r_right: float
    r_left: float
    wheelbase: float

    @property
    def alpha_right(self) -> float:
        return self.r_right / self.wheelbase

    @property
    def alpha_left(self) -> float:
        return -self.r_left / self.wheelbase

    def c_matrix(self) -> np.ndarray:
        """[v, w] = C [wR, wL]: the 4-parameter form of the same model (c11 c22 + c12 c21 = 0)."""
        return np.array(
            [
                [self.r_right / 2.0, self.r_left / 2.0],
                [self.r_right / self.wheelbase, -self.r_left / self.wheelbase],
            ]
        )

    def as_array(self) -> np.ndarray:
        return np.array([self.r_right, self.r_left, self.wheelbase], dtype=float)

    def as_dict(self) -> dict[str, float]:
        return {"r_right": self.r_right, "r_left": self.r_left, "wheelbase": self.wheelbase}

    def is_physical(self) -> bool:
        values = self.as_array()
        return bool(np.all(np.isfinite(values)) and np.all(values > 0))

    @classmethod
    def from_array(cls, values: np.ndarray | list[float] | tuple[float, ...]) -> Params:
        r_right, r_left, wheelbase = (float(v) for v in values)
        return cls(r_right, r_left, wheelbase)

    @classmethod
    def from_dict(cls, data: object, *, where: str = "parameters") -> Params:
        """From JSON or TOML numbers; a string ("0.008") or a bool is refused, not converted."""
        if not isinstance(data, dict):
            raise BadInput(f"{where}: expected an object with r_right, r_left, wheelbase in metres")
        values = []
        for name in PARAM_NAMES:
            value = data.get(name)
            try:
                if isinstance(value, bool) or not isinstance(value, int | float):
                    raise TypeError
                values.append(float(value))
            except (TypeError, OverflowError):
                shown = "missing" if name not in data else f"{value!r}"[:40]
                raise BadInput(
                    f"{where}: {name} is {shown}; expected numbers r_right, r_left, wheelbase in metres"
                ) from None
        return cls(*values)

    @classmethod
    def parse(cls, text: str) -> Params:
        """Parse 'R_RIGHT,R_LEFT,WHEELBASE' as the command line takes them: metres, or with a unit.

        Each value may carry its unit (`7.95mm,8.03mm,54.2mm`, `0.795cm`, `0.00795m`); a bare number
        is in metres, as it always was. Whether the values are plausible for the robot is
        `near` 's to say, against the profile's nominal ones.
        """
        parts = [p.strip() for p in text.split(",")]
        values = [_length(p) for p in parts]
        if len(values) != 3 or not all(v is not None and math.isfinite(v) and v > 0 for v in values):
            raise BadInput(
                f"'{text}' is not R_RIGHT,R_LEFT,WHEELBASE: give three positive lengths, in metres "
                "(0.008,0.008,0.053) or with a unit (8mm,8mm,53mm)"
            )
        return cls.from_array([v for v in values if v is not None])

    def near(self, nominal: Params, *, given: str, what: str, robot: str, tolerance: float = 0.5) -> Params:
        """These parameters, if each is within `tolerance` (50 %) of `nominal`; else one sentence.

        A value a thousand times off is a unit slip (millimetres given as metres), which would
        otherwise simulate metre-sized wheels or validate with a 200 m error and exit 0.
        """
        for name in PARAM_NAMES:
            value, reference = getattr(self, name), getattr(nominal, name)
            if abs(value / reference - 1.0) <= tolerance:
                continue
            hint = ""
            for unit in ("mm", "cm"):
                if abs(value / UNITS[unit] / reference - 1.0) <= tolerance:
                    hint = f"; for {UNIT_NAMES[unit]} write the unit: {_with_unit(self, unit)}"
                    break
            raise BadInput(
                f"{what} {given}: {name} {value:g} m is more than {tolerance:.0%} off the {robot}'s "
                f"nominal {reference * 1000:g} mm; a number without a unit is in metres{hint}"
            )
        return self

    @classmethod
    def from_alphas(cls, alpha_right: float, alpha_left: float, r_left: float) -> Params:
        """Paper eq. 19-21: rR = -alpha_R/alpha_L rL, b = rR/alpha_R."""
        r_right = -alpha_right / alpha_left * r_left
        return cls(r_right, r_left, r_right / alpha_right)

    @classmethod
    def from_c_rows(cls, c: np.ndarray) -> tuple[Params, Params]:
        """The physical parameters implied by each row of an unconstrained C matrix.

        Row 1 gives the radii (rR = 2 c11, rL = 2 c12); row 2 gives the wheelbase
        from each radius (b = rR / c21 and b = -rL / c22), averaged. Using the
        radii of row 1 with the ratios of row 2 gives a second reading; when the
        model holds the two agree.
        """
        c = np.asarray(c, dtype=float)
        r_right, r_left = 2.0 * c[0, 0], 2.0 * c[0, 1]
        from_row1 = cls(r_right, r_left, 0.5 * (r_right / c[1, 0] - r_left / c[1, 1]))
        # Row 2 fixes the ratios alpha; take the scale (mean radius) of row 1.
        alpha_r, alpha_l = c[1, 0], c[1, 1]
        mean_r = 0.5 * (r_right + r_left)
        b = 2.0 * mean_r / (alpha_r - alpha_l)
        from_row2 = cls(alpha_r * b, -alpha_l * b, b)
        return from_row1, from_row2
