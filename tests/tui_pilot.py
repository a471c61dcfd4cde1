"""Helpers for the TUI tests: wait for the app to reach a state, read the screen as text."""

from __future__ import annotations

import asyncio
import functools
import html
import re
import time
import unicodedata
from collections.abc import Callable, Coroutine
from typing import Any

from textual import events
from textual.app import App
from textual.keys import _character_to_key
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
# The marker pose the validation used, as ml fitted it (the Results step says it under the tables).
RESULTS["validation_marker"] = {"source": "ml", "forward": 0.0104, "left": -0.0003, "yaw": 0.0017}

_TEXT = re.compile(r'<text class="[^"]*" x="([\d.]+)" y="([\d.]+)"[^>]*>(.*?)</text>')


async def until(pilot: Pilot, condition: Callable[[], object], what: str, timeout: float = 30.0) -> None:
    """Let the app run until `condition()` holds; fail naming `what` after `timeout` seconds."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
        await pilot.pause(0.05)


async def tap(pilot: Pilot, key: str) -> None:
    """Press one key (a name such as 'space', or a character) without `Pilot.press`'s wait for idle.

    `Pilot.press` waits after every key until the whole process's CPU time stops advancing, at
    most a second, twice a key. A simulated run in fast mode, or the Path step planning its
    preview, keeps a worker thread on the CPU: there every key costs up to two seconds (and the
    robot drives on meanwhile). This is the same key event through the same path (the app's
    `on_event`, its bindings, the focused widget), handed over once the app's and the screen's
    queues are worked off. Keys reach the app in order, but not all act at once: a character is
    taken by the focused field, a key bound higher up (End in a field, Escape, a step key) acts
    after bubbling up to its binding, so a later key can overtake it. What a key must have done
    before the next can follow -- a field cleared, a step shown, the robot stopped -- the test
    names with `until` or `at_step`.
    """
    if len(key) == 1:  # a character: named as Pilot.press names it ('.' is full_stop)
        event = events.Key(key if key.isalnum() else _character_to_key(key), key)
    else:
        try:
            char: str | None = unicodedata.lookup(key)
        except KeyError:
            char = None  # a key without a character: enter, up, ctrl+u, ...
        event = events.Key(key, char)
    pilot.app.post_message(event)
    await pilot.pause(0)  # Pilot.pause with a delay: the queues worked off, no wait for idle


async def run_over(pilot: Pilot, timeout: float = 60.0) -> None:
    """Wait until the run has ended and the app has taken in all that follows: the run worker's end
    message, the estimation after it, and the Results step it may go to.

    The run's status turns final with the engine's last event, which comes before the worker's
    end message; a test that leaves the app (or quits it) before all that shuts it down under
    those messages or under a screen still being mounted.
    """
    app = pilot.app
    state = app.state  # type: ignore[attr-defined]

    def over() -> bool:
        ended = not state.run.active and "run" in state.done and not state.estimating
        return ended and bool(getattr(app.screen, "ready", True))

    await until(pilot, over, "the run's end, its estimates and the step shown after them", timeout)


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
