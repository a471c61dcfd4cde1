"""Step 6, Sessions: the saved sessions; open one to replay it through the Run and Results views."""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar

from textual import on, work
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Horizontal
from textual.widgets import Button, DataTable, Input, Label, Static

from labtool.export.tables import mm
from labtool.session.listing import SessionSummary, list_sessions
from labtool.tui.messages import SessionsListed, WorkFailed
from labtool.tui.screens.base import StepScreen

REPLAY_SPEEDS = {"1x": 1.0, "10x": 10.0, "at once": None}


class SessionsScreen(StepScreen):
    STEP = "sessions"
    AUTO_FOCUS = "#sessions"
    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("enter", "replay('at once')", "Open", show=False),
        Binding("o", "replay('at once')", "Open at once"),
        Binding("r", "replay('1x')", "Replay 1x"),
        Binding("f", "replay('10x')", "Replay 10x"),
        Binding("g", "reload", "Reload"),
        *StepScreen.BINDINGS,
    ]

    def __init__(self) -> None:
        super().__init__()
        self._rows: list[SessionSummary] = []

    def compose_body(self) -> ComposeResult:
        with Horizontal(classes="row"):
            yield Label("folder", classes="label")
            yield Input(str(self.state.sessions_root), id="sessions-root", compact=True)
            yield Button("Reload (g)", id="reload", compact=True)
        yield DataTable(id="sessions", cursor_type="row", zebra_stripes=True)
        yield Static("", id="sessions-status", classes="status", markup=False)
        with Horizontal(classes="nav"):
            yield Button("Open at once (o)", id="replay-at-once", compact=True)
            yield Button("Replay 1x (r)", id="replay-1x", compact=True)
            yield Button("Replay 10x (f)", id="replay-10x", compact=True)

    def on_mount(self) -> None:
        super().on_mount()
        self.query_one("#sessions", DataTable).add_columns(
            "session",
            "status",
            "phases",
            "s",
            "method",
            "r_right mm",
            "r_left mm",
            "wheelbase mm",
            "val RMS mm",
        )

    def refresh_view(self) -> None:
        self.action_reload()

    @on(Input.Submitted, "#sessions-root")
    @on(Button.Pressed, "#reload")
    def action_reload(self) -> None:
        root = Path(self.query_one("#sessions-root", Input).value.strip() or ".").expanduser()
        self.state.sessions_root = root
        self._list(root)

    @on(Button.Pressed, "#replay-at-once")
    def _at_once(self) -> None:
        self.action_replay("at once")

    @on(Button.Pressed, "#replay-1x")
    def _one_x(self) -> None:
        self.action_replay("1x")

    @on(Button.Pressed, "#replay-10x")
    def _ten_x(self) -> None:
        self.action_replay("10x")

    @on(DataTable.RowSelected, "#sessions")
    def _selected(self) -> None:
        self.action_replay("at once")

    def action_replay(self, speed: str) -> None:
        table = self.query_one("#sessions", DataTable)
        if not self._rows or table.cursor_row < 0 or table.cursor_row >= len(self._rows):
            self.notify("no session chosen: the list is empty or still loading", severity="warning")
            return
        summary = self._rows[table.cursor_row]
        if summary.status == "unreadable":
            self.post_message(WorkFailed("sessions", summary.error or f"{summary.folder} cannot be read"))
            return
        self.lab.start_replay(summary.folder, REPLAY_SPEEDS[speed])

    @work(thread=True, exclusive=True, group="sessions")
    def _list(self, root: Path) -> None:
        try:
            self.post_message(SessionsListed(list(list_sessions(root)) if root.exists() else []))
        except Exception as exc:
            self.post_message(WorkFailed.of("sessions", exc))

    def on_sessions_listed(self, message: SessionsListed) -> None:
        self._rows = list(message.rows)
        table = self.query_one("#sessions", DataTable)
        table.clear()
        for s in self._rows:
            h = s.headline or {}
            table.add_row(
                s.id,
                s.status,
                "+".join(s.phases) if s.phases else (s.error or "")[:30],
                f"{s.duration:.0f}",
                str(h.get("method", "-")),
                mm(h.get("r_right"), 4),
                mm(h.get("r_left"), 4),
                mm(h.get("wheelbase"), 3),
                mm(h.get("pos_rms"), 1),
            )
        status = self.query_one("#sessions-status", Static)
        if self._rows:
            status.update(
                f"{len(self._rows)} session(s) in {self.state.sessions_root}; Enter opens the one chosen"
            )
        else:
            status.update(f"no sessions in {self.state.sessions_root} yet: run an experiment in step 4")

    def on_work_failed(self, message: WorkFailed) -> None:
        if message.what == "sessions":
            self.query_one("#sessions-status", Static).update(message.message)
