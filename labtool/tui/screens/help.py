"""The help screen: the keys, and what each step needs before the next one."""

from __future__ import annotations

from typing import ClassVar

from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import VerticalScroll
from textual.screen import ModalScreen
from textual.widgets import Markdown

HELP = """\
# labtool — calibrating a robot's odometry

**Keys** (everything works without a mouse)

| key | does |
| --- | --- |
| `1`…`6` | go to a step (when no text field has the focus) |
| `n` / `b` | next / previous step |
| `Tab` / `Shift+Tab` | move between fields and buttons; `Enter` presses a button |
| `Enter` in a field | does its job: connect, check the camera, load images or a profile, plan |
| `Esc` in a field | leave it: the step keys work again |
| `Space` / `Esc` | on the Run step: **stop the robot at once** |
| `↑↓` `←→`, `e` | on the Run step, in a phase you drive: speed, turn, end the phase |
| `g`, `e` | on the Run step, at a taped run: drive it straight (the floor marked), skip it |
| `Ctrl+P` | command palette: every action by name (connect, capture, floor, profile, export, replay) |
| `?` / `F1` | this help; `Esc` closes it |
| `q` / `Ctrl+Q` | quit; during a run it stops the robot at once, then asks (`y` quit, `n` stay) |

A terminal smaller than 80x24 shows a message instead of the steps; behind it
only `Space`/`Esc` (stop) and `q` act, so that nothing typed blind starts the
robot.

**Steps**

1. **Setup** — the robot: its port, typed (`/dev/ttyUSB0`, its stable name
   under `/dev/serial/by-id/`, `socket://HOST:PORT`, `rfc2217://HOST:PORT`,
   or the pty `labtool mock-robot --pty` prints; `→` completes a port found)
   and its baud rate (38400 unless the Khepera's mode switch says otherwise),
   or the simulated robot. *Connect* reads the firmware version and whether
   it takes position targets: then the robot drives with them and stops by
   itself if this computer dies. The camera: a device number or
   `/dev/video*`, a video file, a folder of images, or the simulated camera.
2. **Camera** — hold a printed board (9x6 inner corners unless you say
   otherwise) in front of the camera and press `c` for each view: 10–20 tilted
   views covering the whole image. Per-view RMS and coverage show as they
   come; RMS below 0.2 px is good, above 1 px something is wrong. Then lay a
   board flat on the floor and press `f` for the floor pose (its error is
   measured on held-out corners, in mm). Save the profile (`camera.json`) to
   reuse it. `p` shows the marker on the floor map: check that both LEDs are
   seen everywhere the robot will go. With the simulated camera this is a
   rehearsal (runs track with its exact model) unless *simulated runs track
   with this profile* is ticked.
3. **Path** — generic (random turns, stays within a bound) or a closed loop
   (figure8, circle, square, spin-and-line), its duration and speed, and the
   validation path. The preview shows the path in the camera's view and its
   predicted uncertainty; a path that would leave the view is refused with
   the reason. A circle alone cannot separate the parameters. *Taped runs*
   add straight runs after the others, for a tape measure (docs/procedure.md).
4. **Run** — `s` starts. The camera trajectory and the nominal odometry are
   drawn as the robot drives, with the live estimate (the paper's Fig. 4),
   progress, sample rates, drops and the marker status. `Space` or `Esc`
   stops the robot at once; the session is saved either way. A taped run
   waits: mark the floor under the axle midpoint, press `g`; once the run is
   over, type what the tape reads between the marks.
5. **Results** — wheel radii and wheelbase per method with ± one standard
   deviation σ and σ/CRLB, the ratio to the Cramér–Rao bound of the
   session's own path and noise (1.0: all the information used; `—`: no
   bound, the data cannot identify that parameter); `*` marks the default
   method, and the line under the tables says why. The validation error on
   the validation path (Fig. 10), warnings. Save and export.
6. **Sessions** — every saved session; `o`/`Enter` opens one at once, `r`
   replays it in real time, `f` ten times faster, through the same views.

A dropped SSH connection stops the robot and saves the session. What
OpenCV and the devices' drivers print goes to the app's log
(`~/.local/state/labtool/app.log`, or `$LABTOOL_LOG`), never over the screen.
"""


class HelpScreen(ModalScreen[None]):
    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("escape,q,question_mark,f1", "dismiss", "Close help"),
    ]

    def compose(self) -> ComposeResult:
        with VerticalScroll(id="help-box"):
            yield Markdown(HELP)
