"""Step 4, Run: the robot drives while the camera trajectory, the nominal odometry and the live estimate grow.

Space and Escape stop the robot at once (priority bindings: no focused
widget can swallow them). During a phase the operator drives, the footer shows
the arrows and `e` (the app's `check_action` shows them only then), and the
progress is the time driven, since such a phase has no planned end. A taped
run waits for `g` (the floor marked), and once the run is over the step asks
the length the tape reads for each, one at a time, until all are in the
session. The same view plays back saved sessions.

While a run goes on, the two plots are redrawn once a second, the status line
with every batch (4 a second): a plotext render costs 50 ms, and drawing both
plots with every batch took 1.3 s of the app's 3.5 s of CPU during 3.5 s of a
run on a 2 GHz core, for pictures the eye cannot follow (and, over SSH, the
bytes of both plots each time). Whatever ends or stops the run draws them at
once.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import ClassVar

from textual import on
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Horizontal, Vertical
from textual.widgets import Button, Input, Label, ProgressBar, Static

from labtool.tui.messages import app_words
from labtool.tui.screens.base import StepScreen
from labtool.tui.widgets.plots import FloorPlot, Series, TimePlot, settled_limits

PLOT_PERIOD = 1.0  # s between redraws of the plots while the run goes on
SPEED = Binding.Group("speed", compact=True)  # the footer shows "↑↓ speed ←→ turn e End phase"
TURN = Binding.Group("turn", compact=True)


class RunScreen(StepScreen):
    STEP = "run"
    AUTO_FOCUS = "#start"
    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("space", "app.stop_robot", "Stop robot", priority=True),
        Binding("escape", "app.stop_robot", "Stop", show=False, priority=True),
        Binding("s", "app.start_run", "Start run"),
        # Driving by hand (an operator phase): the arrows steer, e ends the phase.
        Binding("up", "app.drive('up')", "Faster", key_display="↑", priority=True, group=SPEED),
        Binding("down", "app.drive('down')", "Slower", key_display="↓", priority=True, group=SPEED),
        Binding("left", "app.drive('left')", "Left", key_display="←", priority=True, group=TURN),
        Binding("right", "app.drive('right')", "Right", key_display="→", priority=True, group=TURN),
        Binding("e", "app.end_phase", "End phase", priority=True),
        Binding("g", "app.go_taped", "Drive straight", priority=True),  # a taped run, the floor marked
        *StepScreen.BINDINGS,
    ]

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        super().__init__()
        self._clock = clock
        self._plotted_at = -math.inf
        self._asked: object = None  # the taped run whose length the form holds

    def compose_body(self) -> ComposeResult:
        with Horizontal(id="run-plots"):
            yield FloorPlot(id="run-trajectory")
            yield TimePlot(id="run-estimates")
        yield ProgressBar(total=1.0, show_eta=False, id="run-progress")
        yield Static("", id="run-status", classes="status", markup=False)
        yield Static("", id="run-estimate", classes="status", markup=False)
        with Vertical(id="tape-box"):  # after a run with taped runs: the length of each, one at a time
            yield Static("", id="tape-ask", classes="status", markup=False)
            with Horizontal(classes="row"):
                yield Label("tape reads m", classes="label")
                yield Input("", id="tape-metres", compact=True, type="number")
                yield Label("std m", classes="label")
                yield Input("0.001", id="tape-std", compact=True, type="number")
                yield Button("Save length", id="tape-save", compact=True)
        with Horizontal(classes="nav"):
            yield Button("Start run (s)", id="start", variant="success", compact=True)
            yield Button("Stop robot (space)", id="stop", variant="error", compact=True)
            yield Button("Results ›", id="next", compact=True)

    def on_mount(self) -> None:
        super().on_mount()
        self.refresh_view()

    @on(Button.Pressed, "#start")
    def _start(self) -> None:
        self.lab.action_start_run()

    @on(Button.Pressed, "#stop")
    def _stop(self) -> None:
        self.lab.action_stop_robot()

    @on(Button.Pressed, "#next")
    def _next(self) -> None:
        self.lab.action_next_step()

    @on(Button.Pressed, "#tape-save")
    @on(Input.Submitted, "#tape-metres, #tape-std")
    def _save_tape(self) -> None:
        metres = self.query_one("#tape-metres", Input).value
        self.lab.save_taped_length(metres, self.query_one("#tape-std", Input).value)

    def refresh_view(self) -> None:
        run = self.state.run
        now = self._clock()
        if not run.active or now - self._plotted_at >= PLOT_PERIOD:
            self._plotted_at = now
            self._draw_plots()
        if self._paced():
            self.query_one("#run-progress", ProgressBar).update(total=None)  # no planned end
        else:
            self.query_one("#run-progress", ProgressBar).update(total=1.0, progress=self._fraction())
        self.query_one("#run-status", Static).update(self._status_line())
        self.query_one("#run-estimate", Static).update(self._estimate_line())
        self.query_one("#start", Button).disabled = run.active
        self.query_one("#stop", Button).disabled = not run.active
        self._ask_tape()

    def _ask_tape(self) -> None:
        """The next taped run's length asked, with what the wheels say it is; hidden once all are in."""
        state = self.state
        box = self.query_one("#tape-box")
        stamp = state.taped[0] if state.taped and not state.run.active else None
        box.display = stamp is not None
        if stamp is None:
            self._asked = None
            return
        ask = self.query_one("#tape-ask", Static)
        text = (
            f"{stamp.name} of {state.taped_total}: the robot stood still at {stamp.t0:.2f} s and "
            f"{stamp.t1:.2f} s, and the wheels rolled {stamp.rolled:.3f} m between; measure between "
            "the two marks of its axle midpoint and type what the tape reads (Enter saves it)"
        )
        if state.taped_error:
            text += f"\n{state.taped_error}"
        ask.update(text)
        ask.set_class(bool(state.taped_error), "-error")
        if stamp != self._asked:  # a new run to measure: an empty field, and the focus on it
            self._asked = stamp
            field = self.query_one("#tape-metres", Input)
            field.value = ""
            field.focus()

    def _draw_plots(self) -> None:
        run = self.state.run
        tracks = [Series("camera", run.camera_x, run.camera_y, "green")]
        for k, (xs, ys) in enumerate(run.odometry):
            tracks.append(Series("odometry (nominal)" if k == 0 else "", xs, ys, "red"))
        self.query_one("#run-trajectory", FloorPlot).draw(
            title="camera vs nominal odometry", arena=run.arena, tracks=tracks
        )
        nominal = self.lab.profile.nominal
        series = []
        if run.estimates:
            t = [e[0] for e in run.estimates]
            for k, (name, colour) in enumerate(
                (("r_right", "blue"), ("r_left", "orange"), ("wheelbase", "cyan"))
            ):
                ref = getattr(nominal, name)
                series.append(
                    Series(name, t, [100.0 * (e[k + 1] / ref - 1.0) for e in run.estimates], colour)
                )
        self.query_one("#run-estimates", TimePlot).draw(
            title="live estimate (RLS), % from nominal",
            series=series,
            ylabel="%",
            ylim=settled_limits(series, floor=2.0, ceiling=50.0) if series else None,
        )

    def _fraction(self) -> float:
        p = self.state.run.progress
        return 0.0 if p is None else float(p.phase_fraction)

    def _paced(self) -> bool:
        """Whether the phase going on lasts until the operator says (driven by hand, or a taped run)."""
        run = self.state.run
        phase = run.phase
        return run.active and phase is not None and phase.t1 is None and not math.isfinite(phase.duration)

    def _by_hand(self) -> bool:
        """Whether the phase going on is one the operator drives (it lasts until `e`)."""
        run = self.state.run
        return run.active and run.phase is not None and run.phase.kind == "operator" and run.phase.t1 is None

    def _status_line(self) -> str:
        run = self.state.run
        where = "replay of " if run.replay else ""
        head = f"{run.status}: {where}{run.folder.name}" if run.folder else run.status
        if run.status == "idle":
            return "idle: press s (or Start run) to drive the planned path; Space or Escape stops the robot"
        if run.reason and not run.active:
            head += f" ({app_words(run.reason)})"
        p = run.progress
        if p is None:
            return head
        done = f"{p.phase_fraction * 100:.0f}%"
        waiting = self.lab.waiting_tape()
        if self._by_hand() and run.phase is not None:
            done = f"driven by hand {max(0.0, p.t - run.phase.t0):.0f} s (e ends it)"
        elif waiting is not None:
            k, tape = waiting
            done = (
                f"{k} of {len(self.lab.taped_runs)}: mark the floor under the axle midpoint, then g drives "
                f"{tape.metres:g} m straight (e skips it)"
            )
        elif self._paced():
            done = "driving straight"
        return (
            f"{head} | {p.phase} {done} t {p.t:.1f} s | enc {p.encoder_rate:.1f} Hz "
            f"cam {p.camera_rate:.1f} Hz | missing {p.missing_poses} late {p.late_ticks} "
            f"faults {p.link_faults} | marker {p.marker}"
        )

    def _estimate_line(self) -> str:
        """The newest live estimate, labelled with what it assumes: rls does not fit the marker's pose on
        the robot (ml does, on the Results step), so it takes the camera poses as the configured marker
        puts them at the axle."""
        run = self.state.run
        if not run.estimates:
            return f"{LIVE_LABEL}: waiting for enough motion" if run.active else ""
        _, rr, rl, b = run.estimates[-1]
        if not all(math.isfinite(v) for v in (rr, rl, b)):
            return f"{LIVE_LABEL}: not determined yet"
        return (
            f"{LIVE_LABEL}: r_right {rr * 1000:.4f} mm, r_left {rl * 1000:.4f} mm, "
            f"wheelbase {b * 1000:.3f} mm"
        )


LIVE_LABEL = "live rls (marker as configured)"
