"""Step 3, Path: what the robot will drive, previewed in the arena with its predicted uncertainty.

The form is built from the one description of the path choice
(labtool/planning/choice.py: `PathPlan`'s fields and defaults, `PATH_NUMBERS`,
`DIRECTION_WORDS`), the same the commands declare their path options from,
and checked by `PathPlan.check`, so the app and `labtool run` accept the same
paths. Every change re-plans (after a short pause in typing) in a worker: the
phases are predicted from the robot's start pose with the engine's own
checks, so a path the engine would refuse is refused here first, with the
same reason.
"""

from __future__ import annotations

from dataclasses import replace

from textual import on, work
from textual.app import ComposeResult
from textual.containers import Horizontal, Vertical, VerticalScroll
from textual.timer import Timer
from textual.widgets import Button, Input, Label, Select, Static

from labtool.errors import BadInput, LabtoolError
from labtool.kinematics.profiles import RobotProfile
from labtool.planning.arena import Arena
from labtool.planning.bound import planned_bound, predict_phases
from labtool.planning.choice import DIRECTION_WORDS, OPERATOR, PATH_NUMBERS, TAPED_LENGTH
from labtool.planning.paths import CLOSED_LOOP_KINDS, PATH_KINDS, SQUARE_DIRECTIONS, PathRejected
from labtool.tui.choices import PathChoice
from labtool.tui.lab import arena_for
from labtool.tui.messages import PathPreviewed, app_words
from labtool.tui.screens.base import StepScreen
from labtool.tui.widgets.plots import FloorPlot, Series
from labtool.tui.widgets.toggles import Check


def kind_label(kind: str) -> str:
    return f"{kind} (closed loop)" if kind in CLOSED_LOOP_KINDS else f"{kind} (open)"


def preview_path(
    choice: PathChoice, profile: RobotProfile, arena: Arena | None, pose0: tuple[float, float, float]
) -> PathPreviewed:
    """The planned phases in the arena and the identification's predicted bound, or why they are refused."""
    try:
        plans = choice.plans(profile)
    except BadInput as exc:
        return PathPreviewed([], str(exc))
    try:
        predictions = predict_phases(plans, profile, arena=arena, pose0=pose0)
    except PathRejected as exc:  # drawn anyway, to show where it would go
        return PathPreviewed(predict_phases(plans, profile, arena=None, pose0=pose0, checked=False), str(exc))
    identification = [p for name, p in predictions if name == "identification"]
    if not identification:  # driven by the operator: nothing to predict
        return PathPreviewed(predictions, None, None)
    bound = planned_bound(identification, profile)
    identifiability = {
        "std": bound.std,
        "condition": bound.condition,
        "ok": bound.ok,
        "message": bound.message,
        "marker": bound.marker,
        "marker_note": bound.marker_note,
        "slip_note": bound.slip_note,
    }
    return PathPreviewed(predictions, None, identifiability)


class PathScreen(StepScreen):
    STEP = "path"
    AUTO_FOCUS = "#kind"

    def __init__(self) -> None:
        super().__init__()
        self._debounce: Timer | None = None
        # Each reading of the form counts one up. A preview still being planned when the form is
        # read again (a good number, then at once a bad one) answers an older form: it must not
        # overwrite the newer verdict, nor mark a path ok that the form no longer holds.
        self._generation = 0

    def compose_body(self) -> ComposeResult:
        choice = self.state.path
        kinds = [(kind_label(k), k) for k in PATH_KINDS] + [("operator (arrow keys)", OPERATOR)]
        with Horizontal(id="path-columns"):
            with VerticalScroll(classes="panel", id="path-form") as panel:
                panel.border_title = "Path"
                with Horizontal(classes="row"):
                    yield Label("identification", classes="label")
                    yield Select(kinds, value=choice.kind, allow_blank=False, id="kind", compact=True)
                with Horizontal(classes="row"):
                    yield Label("validation", classes="label")
                    yield Select(
                        kinds,
                        value=choice.validation_path,
                        allow_blank=False,
                        id="validation-kind",
                        compact=True,
                    )
                for number in PATH_NUMBERS:
                    with Horizontal(classes="row"):
                        yield Label(f"{number.label} {number.unit}", classes="label")
                        value = f"{getattr(choice, number.name):g}"
                        yield Input(value, id=number.name, compact=True, type="number")
                with Horizontal(classes="row"):
                    yield Label("direction", classes="label")
                    yield Select(
                        [(DIRECTION_WORDS[d], d) for d in SQUARE_DIRECTIONS],
                        value=choice.direction,
                        allow_blank=False,
                        id="direction",
                        compact=True,
                    )
                with Horizontal(classes="row"):
                    yield Label("seed", classes="label")
                    yield Input(str(choice.seed), id="seed", compact=True, type="integer")
                yield Check("follow with the camera", choice.follow, id="follow", compact=True)
                # Straight runs for a tape after the others (docs/procedure.md): each waits for g.
                with Horizontal(classes="row"):
                    yield Label("taped runs", classes="label")
                    yield Input(str(choice.taped_runs), id="taped-runs", compact=True, type="integer")
                with Horizontal(classes="row"):
                    yield Label(f"{TAPED_LENGTH.label} {TAPED_LENGTH.unit}", classes="label")
                    yield Input(f"{choice.taped_length:g}", id="taped-length", compact=True, type="number")
            with Vertical(classes="panel", id="path-preview") as panel:
                panel.border_title = "Planned path in the arena"
                yield FloorPlot(id="path-plot")
        with VerticalScroll(id="path-verdict-box"):  # the whole verdict, scrolled when it is long
            yield Static("planning...", id="path-verdict", classes="status", markup=False)
        with Horizontal(classes="nav"):
            yield Button("Next: run ›", id="next", compact=True)

    def on_mount(self) -> None:
        super().on_mount()
        self._schedule_preview(0.0)

    @on(Input.Changed)
    @on(Select.Changed)
    @on(Check.Changed)
    def _changed(self) -> None:
        self._schedule_preview(0.3)

    @on(Input.Submitted)
    def _entered(self) -> None:
        """Enter in a number: plan with it now, without waiting for the pause in typing."""
        self._schedule_preview(0.0)

    @on(Button.Pressed, "#next")
    def _next(self) -> None:
        self.lab.action_next_step()

    def refresh_view(self) -> None:
        self._schedule_preview(0.0)  # the camera (and so the arena) may have changed

    def _schedule_preview(self, delay: float) -> None:
        if self._debounce is not None:
            self._debounce.stop()
        self._debounce = self.set_timer(delay, self._plan) if delay > 0 else None
        if delay <= 0:
            self._plan()

    def _read_choice(self) -> PathChoice:
        """The form as a PathPlan, checked as the commands check their path options."""
        values: dict[str, object] = {}
        for number in PATH_NUMBERS:
            text = self.query_one(f"#{number.name}", Input).value
            try:
                values[number.name] = float(text)
            except ValueError:
                raise BadInput(f"the {number.label}: '{text}' is not a number") from None
        text = self.query_one("#seed", Input).value.strip()
        try:
            seed = int(text or 0)
        except ValueError:
            raise BadInput(f"the seed {text!r} is a whole number from 0") from None
        text = self.query_one("#taped-runs", Input).value.strip()
        try:
            taped_runs = int(text or 0)
        except ValueError:
            raise BadInput(f"the taped runs {text!r} are a whole number from 0") from None
        text = self.query_one("#taped-length", Input).value
        try:
            taped_length = float(text)
        except ValueError:
            raise BadInput(f"the {TAPED_LENGTH.label}: '{text}' is not a number") from None
        choice = replace(
            self.state.path,
            taped_runs=taped_runs,
            taped_length=taped_length,
            kind=str(self.query_one("#kind", Select).value),
            validation_kind=str(self.query_one("#validation-kind", Select).value),
            direction=str(self.query_one("#direction", Select).value),
            seed=seed,
            follow=self.query_one("#follow", Check).value,
            **values,  # type: ignore[arg-type]
        )
        choice.check()
        return choice

    def commit(self) -> str | None:
        """Take the form as it is now, even while the preview still waits for typing to pause.

        Returns what is wrong with the form, or None. A changed path is
        planned again; the engine checks it once more before the robot moves.
        """
        if not self.ready:
            return None
        try:
            choice = self._read_choice()
        except LabtoolError as exc:
            return str(exc)
        if choice != self.state.path:
            self.state.path = choice
            self.state.path_problem = None
            self._schedule_preview(0.0)
        return None

    def _plan(self) -> None:
        self._generation += 1
        try:
            choice = self._read_choice()
        except LabtoolError as exc:
            self.state.path_ok = False
            self._verdict(str(exc), ok=False)
            return
        self.state.path = choice
        arena = arena_for(self.state.camera, self.state.calibration)
        self._plan_worker(choice, arena, self.lab.start_pose(), self._generation)

    @work(thread=True, exclusive=True, group="path")
    def _plan_worker(
        self, choice: PathChoice, arena: Arena | None, pose0: tuple[float, float, float], generation: int
    ) -> None:
        try:
            message = preview_path(choice, self.lab.profile, arena, pose0)
        except Exception as exc:
            message = PathPreviewed([], f"could not plan this path: {exc.__class__.__name__}: {exc}")
        message.generation = generation
        self.post_message(message)

    def on_path_previewed(self, message: PathPreviewed) -> None:
        if message.generation != self._generation:
            return  # planned from a form that has been read again since
        arena = arena_for(self.state.camera, self.state.calibration)
        colours = {"identification": "blue", "validation": "orange"}
        tracks = [Series(name, p.x, p.y, colours.get(name, "default")) for name, p in message.predictions]
        self.query_one("#path-plot", FloorPlot).draw(
            title="planned (nominal parameters)", arena=arena, tracks=tracks
        )
        if message.rejected is not None:
            self.state.path_ok, self.state.path_problem = False, message.rejected
            self._verdict(f"refused: {app_words(message.rejected)}", ok=False)
            return
        self.state.path_ok, self.state.path_problem = True, None
        parts = []
        for name, p in message.predictions:
            parts.append(
                f"{name} {p.length:.1f} m in {p.t[-1]:.0f} s, ends {p.closure * 1000:.0f} mm from its start"
            )
        if OPERATOR in (self.state.path.kind, self.state.path.validation_path):
            parts.append(
                "you drive the operator phase on the Run step: ↑ ↓ speed, ← → turn, e ends the phase; "
                "turn both ways and drive straight too"
            )
        if self.state.path.taped_runs:
            parts.append(
                "after the last phase each taped run waits on the Run step: mark the floor under the "
                "axle midpoint, press g, and type what the tape reads once the run is over"
            )
        ident = message.identifiability or {}
        std = ident.get("std") or {}
        if std and ident.get("ok", True):
            marker = "marker fitted" if ident.get("marker") else "marker as configured"
            parts.append(
                f"predicted σ (CRLB, 2 mm/1.5° camera, {marker}): "
                f"r_right {std['r_right'] * 1e3:.4f} mm, r_left {std['r_left'] * 1e3:.4f} mm, "
                f"wheelbase {std['wheelbase'] * 1e3:.4f} mm"
            )
            if ident.get("marker_note"):
                parts.append(str(ident["marker_note"]))
        elif std:  # singular information: the bound does not exist, whatever a pseudo-inverse says
            parts.append("predicted σ (CRLB): — for every parameter, the path cannot identify them")
        if not ident.get("ok", True):
            parts.append(f"warning: {app_words(str(ident.get('message')))}")
        if arena is None:
            parts.append("no camera calibration yet: the arena is not known, so it is not checked")
        text = "; ".join(parts)
        if ident.get("slip_note"):  # its own line under the preview: the session would be too short
            text += f"\nwarning: {ident['slip_note']}"
        self._verdict(text, ok=bool(ident.get("ok", True)))
        self.lab.mark_done("path")
        self.update_steps()

    def _verdict(self, text: str, *, ok: bool) -> None:
        verdict = self.query_one("#path-verdict", Static)
        verdict.update(text)
        verdict.set_class(not ok, "-error")
