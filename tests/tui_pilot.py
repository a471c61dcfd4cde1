"""Helpers for the TUI tests: wait for the app to reach a state, read the screen as text."""

from __future__ import annotations

import asyncio
import functools
import html
import re
import time
from collections.abc import Callable, Coroutine
from typing import Any

from textual.app import App
from textual.pilot import Pilot

# A results object of the `labtool estimate --json` shape (docs/cli.md), fixed: the screens' tests must not
# change when an estimator is tuned. Values from a simulated 20 s + 10 s session.
RESULTS = {
    "session": "20261213T101500Z-generic",
    "default": "ml",
    "methods": {
        "paper": {
            "r_right": 0.0079515,
            "r_left": 0.0080306,
            "wheelbase": 0.054218,
            "std": {"r_right": 1.3e-6, "r_left": 1.5e-6, "wheelbase": 7.1e-5},
            "crlb_ratio": {"r_right": 11.2, "r_left": 13.9, "wheelbase": 38.8},
        },
        "four_param": {
            "c11": 0.00397,
            "c12": 0.00402,
            "c21": 0.1467,
            "c22": -0.1482,
            "implied": {"row1": {"r_right": 0.0079379, "r_left": 0.0080469, "wheelbase": 0.054227}},
        },
        "ml": {
            "r_right": 0.0079502,
            "r_left": 0.0080306,
            "wheelbase": 0.054192,
            "std": {"r_right": 1.0e-7, "r_left": 1.0e-7, "wheelbase": 2.0e-6},
        },
    },
    "crlb": {"r_right": 1.0e-7, "r_left": 1.0e-7, "wheelbase": 2.0e-6},
    "validation": {
        "nominal": {"pos_rms": 0.0764, "pos_max": 0.1414, "pos_final": 0.0447, "heading_rms": 0.259},
        "ml": {"pos_rms": 0.0002, "pos_max": 0.0004, "pos_final": 0.0003, "heading_rms": 0.00227},
    },
}
RESULTS["identifiability"] = {"condition": 8.1, "ok": True, "message": ""}
RESULTS["warnings"] = ["the robot turned almost only counter-clockwise (a fixed warning for the layout)"]

_TEXT = re.compile(r'<text class="[^"]*" x="([\d.]+)" y="([\d.]+)"[^>]*>(.*?)</text>')


async def until(pilot: Pilot, condition: Callable[[], object], what: str, timeout: float = 60.0) -> None:
    """Let the app run until `condition()` holds; fail naming `what` after `timeout` seconds."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
        await pilot.pause(0.05)


async def at_step(pilot: Pilot, step: str, timeout: float = 10.0) -> None:
    """Wait until `step` is the screen shown and it has finished composing."""
    app = pilot.app

    def shown() -> bool:
        screen = app.screen
        return getattr(screen, "STEP", None) == step and bool(getattr(screen, "ready", False))

    await until(pilot, shown, f"the {step} step", timeout)


def screen_text(app: App) -> str:
    """What the terminal shows, line by line (from the app's own screenshot)."""
    rows: dict[float, list[tuple[float, str]]] = {}
    for m in _TEXT.finditer(app.export_screenshot()):
        rows.setdefault(float(m.group(2)), []).append((float(m.group(1)), html.unescape(m.group(3))))
    lines = ["".join(t for _, t in sorted(parts)) for _, parts in sorted(rows.items())]
    return "\n".join(line.replace("\xa0", " ") for line in lines)


def sync(test: Callable[..., Coroutine[Any, Any, None]]) -> Callable[..., None]:
    """Run an async test on its own event loop (the suite has no asyncio plugin); fixtures pass through."""

    @functools.wraps(test)
    def run(*args: Any, **kwargs: Any) -> None:
        asyncio.run(test(*args, **kwargs))

    return run
