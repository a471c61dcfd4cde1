"""Terminal plots (plotext through textual-plotext): the floor seen from above, and quantities over time.

Character-cell plots are what an SSH session can show; braille dots give them
2x4 sub-cell resolution. Long series are thinned to a few hundred points
before drawing: a terminal column cannot show more, and plotext is pure Python.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from rich.text import Text
from textual.app import RenderResult
from textual_plotext import PlotextPlot

from labtool.planning.arena import Arena

MAX_POINTS = 600


@dataclass(frozen=True)
class Series:
    label: str
    x: Sequence[float] | np.ndarray
    y: Sequence[float] | np.ndarray
    color: str = "default"


def thin(x: Sequence[float] | np.ndarray, y: Sequence[float] | np.ndarray) -> tuple[list[float], list[float]]:
    """At most MAX_POINTS evenly spaced points, the last one always kept; NaNs dropped."""
    xa = np.asarray(x, dtype=float)
    ya = np.asarray(y, dtype=float)
    keep = np.isfinite(xa) & np.isfinite(ya)
    xa, ya = xa[keep], ya[keep]
    if xa.size > MAX_POINTS:
        idx = np.unique(np.linspace(0, xa.size - 1, MAX_POINTS).astype(int))
        xa, ya = xa[idx], ya[idx]
    return xa.tolist(), ya.tolist()


class SafePlot(PlotextPlot):
    """A plot that, should plotext fail to lay it out, says so in its place instead of ending the app.

    plotext raises IndexError on a few layouts (a legend with every point outside the limits,
    a plot a few cells wide); a drawing is never worth a traceback.
    """

    def render(self) -> RenderResult:
        try:
            return super().render()
        except Exception as exc:  # plotext's own layout failure: the rest of the screen stays
            return Text(f"(this plot cannot be drawn at this size: {exc.__class__.__name__})", style="dim")


class FloorPlot(SafePlot):
    """The arena the camera sees (metres, floor frame) with tracks on it and, optionally, the marker."""

    def draw(
        self,
        *,
        title: str,
        arena: Arena | None,
        tracks: Sequence[Series] = (),
        marker: tuple[float, float] | None = None,
        marker_label: str = "marker",
    ) -> None:
        plt = self.plt
        plt.clear_figure()
        plt.title(title)
        if arena is not None:
            poly = np.vstack([arena.polygon, arena.polygon[:1]])
            plt.plot(poly[:, 0].tolist(), poly[:, 1].tolist(), color="gray", marker="braille")
            lo, hi = arena.polygon.min(axis=0), arena.polygon.max(axis=0)
            pad = 0.05 * (hi - lo)
            plt.xlim(float(lo[0] - pad[0]), float(hi[0] + pad[0]))
            plt.ylim(float(lo[1] - pad[1]), float(hi[1] + pad[1]))
        for s in tracks:
            xs, ys = thin(s.x, s.y)
            if xs and arena is not None:  # a path that leaves the view runs along its edge
                xs = np.clip(xs, float(lo[0] - pad[0]), float(hi[0] + pad[0])).tolist()
                ys = np.clip(ys, float(lo[1] - pad[1]), float(hi[1] + pad[1])).tolist()
            if xs:
                plt.plot(xs, ys, label=s.label, color=s.color, marker="braille")
        if marker is not None:
            plt.scatter([marker[0]], [marker[1]], label=marker_label, color="red", marker="@")
        plt.xlabel("x (m)")
        self.refresh()


class TimePlot(SafePlot):
    """Quantities over session time, one line each."""

    def draw(
        self,
        *,
        title: str,
        series: Sequence[Series],
        ylabel: str = "",
        xlabel: str = "t (s)",
        ylim: tuple[float, float] | None = None,
    ) -> None:
        plt = self.plt
        plt.clear_figure()
        if title:  # else on the widget's border (it stays when plotext drops a title to fit)
            plt.title(title)
        for s in series:
            xs, ys = thin(s.x, s.y)
            if ylim is not None:
                ys = np.clip(ys, *ylim).tolist()  # a wild first estimate must not flatten the rest
            if xs:
                plt.plot(xs, ys, label=s.label, color=s.color, marker="braille")
        if ylim is not None:
            plt.ylim(*ylim)
        plt.xlabel(xlabel)
        if ylabel:
            plt.ylabel(ylabel)
        self.refresh()


def settled_limits(series: Sequence[Series], *, floor: float, ceiling: float) -> tuple[float, float]:
    """Symmetric limits around zero that fit the later half of each converging series.

    A recursive estimate starts far off and settles; limits from the whole
    series would squash the part worth reading into one row of the plot.
    """
    span = floor
    for s in series:
        values = np.asarray(s.y, dtype=float)
        tail = np.abs(values[values.size // 2 :])
        tail = tail[np.isfinite(tail)]
        if tail.size:
            span = max(span, 1.5 * float(np.max(tail)))
    span = min(span, ceiling)
    return -span, span
