"""What every step screen shares: the step bar on top, the keys at the bottom, a body in between."""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar, cast

from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Vertical
from textual.screen import Screen
from textual.widgets import Footer, Static

from labtool.tui.widgets.step_bar import StepBar

if TYPE_CHECKING:
    from labtool.tui.app import LabtoolApp
    from labtool.tui.state import LabState

MIN_SIZE = (80, 24)
TOO_SMALL = (
    f"The terminal is too small for labtool: it needs {MIN_SIZE[0]} columns x {MIN_SIZE[1]} rows.\n\n"
    "Enlarge the window (or the SSH client's) and this message goes away;\n"
    "a run in progress goes on, and Space or Escape still stops the robot."
)


class StepScreen(Screen[None]):
    STEP: ClassVar[str] = ""
    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("n", "app.next_step", "Next"),
        Binding("b", "app.previous_step", "Back"),
        Binding("escape", "leave_field", "Leave field", show=False),
    ]

    def __init__(self) -> None:
        super().__init__()
        self.ready = False  # composed and mounted: safe to redraw

    @property
    def lab(self) -> LabtoolApp:
        return cast("LabtoolApp", self.app)

    @property
    def state(self) -> LabState:
        return self.lab.state

    def compose(self) -> ComposeResult:
        yield StepBar(id="steps")
        with Vertical(classes="step-body"):
            yield from self.compose_body()
        yield Static(TOO_SMALL, id="too-small")
        yield Footer()

    def compose_body(self) -> ComposeResult:
        yield from ()

    def action_leave_field(self) -> None:
        """Escape leaves a text field, so that the step keys (1-6, n, b) work again."""
        self.set_focus(None)

    def on_mount(self) -> None:
        self.query_one(StepBar).current = self.STEP
        self.ready = True

    def on_screen_resume(self) -> None:
        if self.ready:
            self.update_steps()
            self.refresh_view()

    def update_steps(self) -> None:
        self.query_one(StepBar).done = frozenset(self.state.done)

    def refresh_view(self) -> None:
        """Redraw from the app's state (after coming back to this step, or new results)."""
