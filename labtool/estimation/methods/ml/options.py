"""What a caller can ask of ml, and the window length of long tracks."""

from __future__ import annotations

from dataclasses import dataclass

from labtool.kinematics.params import Params


@dataclass
class MLOptions:
    time_offset: bool | None = None  # None: fit it and keep it only if significant
    robust: bool = True  # Huber loss at 3 sigma
    max_iter: int = 40  # Gauss-Newton steps per pass
    covariance: bool = True  # False: the point estimate only (cross-validation folds)
    one_step: bool = False  # a single Gauss-Newton step from the start, unchecked (start already near)
    starts: tuple[tuple[str, Params], ...] = ()  # further starts (name, params): the lowest cost is kept
    marker: bool | None = None  # fit the marker's pose: None, where the data identify it


# s: a track longer than 1.5 times this is fitted in windows of about this length, each with its own
# start pose. Each encoder reading's rounding turns the arcs either side of it, and the positions
# after it all move by a few micrometres: a random walk that outgrows a white-noise standard
# deviation shrinking as 1/sqrt(T) (`labtool simulate`'s hour: ml 6-7 sigma off, all three by one
# scale; the same world read by encoders 100 times finer, 1.2 sigma). Windows stop the walk, and
# cost 100 s sessions nothing (docs/estimation.md, "Encoder rounding on long sessions").
ROUNDING_WINDOW = 120.0
