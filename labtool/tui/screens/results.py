"""Step 5, Results: the parameters per method with their uncertainty, the validation error, exports.

The tables are labtool/export/tables.py's rows and headers, the same `labtool estimate` prints
(a skid-steer's "eff. wheelbase mm" included), and so are the lines under them: what `*` marks
and why that method is the default, the marker pose the validation used, what ± and σ/CRLB
mean, the 4-parameter consistency and every warning. Those lines scroll (Tab to them, then the
arrows) when a terminal of 80x24 cannot show them all.
"""

from __future__ import annotations

from typing import Any, ClassVar

from rich.cells import cell_len
from rich.text import Text
from textual import on
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Horizontal, VerticalScroll
from textual.widgets import Button, DataTable, Label, Static

from labtool.export.tables import (
    PARAMETER_HEADER,
    VALIDATION_HEADER,
    legend_lines,
    note_lines,
    parameter_rows,
    title_line,
    validation_caption,
    validation_marker_lines,
    validation_rows,
)
from labtool.tui.messages import app_words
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
        with VerticalScroll(id="notes"):
            yield Static("", id="warnings", markup=False)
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
        results = state.results
        if results is None:
            _fill(params, PARAMETER_HEADER, [])
            _fill(validation, VALIDATION_HEADER, [])
            title.update(
                "estimating the parameters..."
                if state.estimating
                else "no results yet: run an experiment (step 4) or open a saved session (step 6)"
            )
            self._fig10("validation error (Fig. 10)", [])
            self.query_one("#warnings", Static).update("")
            return
        title.update(title_line(results))
        _fill(params, *parameter_rows(results, truth=state.truth, nominal=self.lab.profile.nominal))
        _fill(validation, *validation_rows(results))
        series = []
        for method, data in (state.series or {}).items():
            series.append(
                Series(
                    method, data["t"], [1000.0 * v for v in data["pos_error"]], COLOURS.get(method, "blue")
                )
            )
        self._fig10("validation position error (Fig. 10)" if series else self._no_validation(results), series)
        # Most important first, so that a short terminal shows it without scrolling: why the
        # default, the warnings, then what the table's marks mean.
        legend, notes = legend_lines(results), note_lines(results)
        warnings = [line for line in notes if line.startswith("warning:")] or ["no warnings"]
        others = [n for n in notes if not n.startswith("warning:")]
        lines = [*legend[:1], *warnings, *validation_marker_lines(results), *others, *legend[1:]]
        # Fig. 10 beside the table says it is the validation phase; say so when it is not.
        if not results.get("validation") and validation_caption(results):
            lines.insert(0, str(validation_caption(results)))
        self.query_one("#warnings", Static).update("\n".join(app_words(line) for line in lines))

    def _fig10(self, title: str, series: list[Series]) -> None:
        """The title goes on the plot's border, which plotext cannot drop when the plot is short."""
        plot = self.query_one("#fig10", TimePlot)
        plot.border_title = title
        plot.draw(title="", series=series, ylabel="mm")

    def _no_validation(self, results: dict[str, Any]) -> str:
        """The empty Fig. 10's sentence: why there is no validation error over time to draw."""
        run = self.state.run
        if run.folder == self.state.results_folder and run.status == "aborted":
            return "no validation: the run stopped before it"
        cross = "; cross-validated (beside)" if results.get("cross_validation") else ""
        return "no validation phase" + cross


def _fill(table: DataTable, header: list[str], rows: list[list[str]]) -> None:
    """`rows` under `header` (a skid-steer's names the wheelbase "eff. wheelbase mm"), in the table's
    fixed columns: DataTable.clear(columns=True) leaves a stale render cache. Each column is as wide
    as its widest cell at once: the table measures new rows only when idle, and a row drawn before
    that keeps its cells cut to the old width (its render cache does not know the width)."""
    for i, (column, label) in enumerate(zip(table.ordered_columns, header, strict=True)):
        if column.label.plain != label:
            column.label = Text(label)
        column.content_width = max(cell_len(cell) for cell in [label, *(row[i] for row in rows)])
    table.clear()  # after the labels: it drops the cached header row with the rows
    table.add_rows(rows)
