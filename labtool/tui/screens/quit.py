"""The question `q` asks during a run: the robot is already stopping; leave the app, or stay?

A stray `q` (a field that had lost the focus, a key typed in the wrong window) used to end
the app in the middle of an experiment. Now it stops the robot at once -- the one thing a
quit must do -- and this screen asks whether to leave; staying keeps the saved session on
the Run and Results steps.
"""

from __future__ import annotations

from typing import ClassVar

from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Horizontal, Vertical
from textual.screen import ModalScreen
from textual.widgets import Button, Static


class QuitScreen(ModalScreen[bool]):
    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("y,q", "answer(True)", "Quit", priority=True),
        Binding("n,escape", "answer(False)", "Stay", priority=True),
    ]

    def __init__(self, *, replay: bool = False) -> None:
        super().__init__()
        self._replay = replay

    def compose(self) -> ComposeResult:
        what = "The replay is stopped." if self._replay else (
            "The robot is stopping and the session is being saved."
        )
        with Vertical(id="quit-box"):
            yield Static(f"{what}\nQuit labtool?", id="quit-question")
            with Horizontal(id="quit-buttons"):
                yield Button("Quit (y)", id="quit-yes", variant="error", compact=True)
                yield Button("Stay (n)", id="quit-no", variant="primary", compact=True)

    def on_mount(self) -> None:
        self.query_one("#quit-no", Button).focus()  # Enter stays: leaving takes a deliberate y

    def on_button_pressed(self, event: Button.Pressed) -> None:
        self.dismiss(event.button.id == "quit-yes")

    def action_answer(self, leave: bool) -> None:
        self.dismiss(leave)
