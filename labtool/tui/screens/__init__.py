"""One module per step of the app, plus the help screen.

A screen draws a step and reacts to keys; the blocking work it starts lives in `labtool.tui.lab`
and comes back as `labtool.tui.messages`. So screens import those, the widgets, Textual, the
core packages and `protocols` (for constants such as the baud rates), but no `drivers` module:
a device is touched only in `lab`'s functions, which the screens call from thread workers, never
on the event loop.
"""
