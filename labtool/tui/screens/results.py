"""Step 5, Results: the parameters per method with their uncertainty, the validation error, exports.

The tables are labtool/export/tables.py's rows, the same `labtool estimate` prints.
"""

from __future__ import annotations

from typing import ClassVar

from textual import on
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Horizontal
from textual.widgets import Button, DataTable, Label, Static

from labtool.export.tables import (
    PARAMETER_HEADER,
    VALIDATION_HEADER,
    note_lines,
    parameter_rows,
    title_line,
    validation_caption,
    validation_rows,
)
from labtool.tui.screens.base import StepScreen
from labtool.tui.widgets.plots import Series, TimePlot

EXPORTS = (("ros-yaml", "ROS YAML"), ("mat", "MAT"), ("report", "report"))
COLOURS = {"nominal": "red", "paper": "orange", "four_param": "magenta", "ml": "green"}


class ResultsScreen(StepScreen):
    STEP = "results"
    AUTO_FOCUS = "#save"
    BINDINGS: ClassVar[list[BindingType]] = [
        *StepScreen.BINDINGS,
        Binding("w", "save", "Save"),
        Binding("e", "export('ros-yaml')", "ROS YAML"),
    ]

    def compose_body(self) -> ComposeResult:
        yield Static(
            "no results yet: run an experiment or open a saved session", id="results-title", markup=False
        )
        yield DataTable(id="params", cursor_type="none", zebra_stripes=True)
        with Horizontal(id="results-lower"):
            yield DataTable(id="validation", cursor_type="none")
            yield TimePlot(id="fig10")
        yield Static("", id="warnings", classes="status", markup=False)
        with Horizontal(classes="nav"):
            yield Button("Save (w)", id="save", compact=True)
            yield Label("export:", classes="label")
            for fmt, label in EXPORTS:
                yield Button(label, id=f"export-{fmt}", compact=True)

    def on_mount(self) -> None:
        super().on_mount()
        self.query_one("#params", DataTable).add_columns(*PARAMETER_HEADER)
        self.query_one("#validation", DataTable).add_columns(*VALIDATION_HEADER)
        self.refresh_view()

    @on(Button.Pressed, "#save")
    def action_save(self) -> None:
        self.lab.save_results()

    @on(Button.Pressed)
    def _export(self, event: Button.Pressed) -> None:
        if event.button.id and event.button.id.startswith("export-"):
            self.action_export(event.button.id.removeprefix("export-"))

    def action_export(self, fmt: str) -> None:
        self.lab.export_results(fmt)

    def refresh_view(self) -> None:
        state = self.state
        title = self.query_one("#results-title", Static)
        params = self.query_one("#params", DataTable)
        validation = self.query_one("#validation", DataTable)
        # Fixed columns, rows replaced: DataTable.clear(columns=True) leaves a stale render cache.
        params.clear()
        validation.clear()
        results = state.results
        if results is None:
            title.update(
                "estimating the parameters..."
                if state.estimating
                else "no results yet: run an experiment (step 4) or open a saved session (step 6)"
            )
            self.query_one("#fig10", TimePlot).draw(title="validation error (Fig. 10)", series=[])
            self.query_one("#warnings", Static).update("")
            return
        title.update(title_line(results))
        params.add_rows(parameter_rows(results, truth=state.truth, nominal=self.lab.profile.nominal)[1])
        validation.add_rows(validation_rows(results)[1])
        series = []
        for method, data in (state.series or {}).items():
            series.append(
                Series(
                    method, data["t"], [1000.0 * v for v in data["pos_error"]], COLOURS.get(method, "blue")
                )
            )
        self.query_one("#fig10", TimePlot).draw(
            title="validation position error (Fig. 10)", series=series, ylabel="mm"
        )
        notes = note_lines(results)
        # Fig. 10 beside the table says it is the validation phase; say so when it is not.
        if not results.get("validation") and validation_caption(results):
            notes.insert(0, str(validation_caption(results)))
        if not results.get("warnings"):
            notes.append("no warnings")
        self.query_one("#warnings", Static).update("\n".join(notes))
