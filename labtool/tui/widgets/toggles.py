"""Radio buttons and checkboxes whose state is in the glyph, not only in its colour.

Textual draws the same `●` (and `X`) whether the button is on or off and tells them apart
by colour alone, which a monochrome SSH client, a colour-blind operator or a screenshot in
a bug report loses: here on and off are different characters.
"""

from __future__ import annotations

from textual.content import Content
from textual.widgets import Checkbox, RadioButton


class Radio(RadioButton):
    """`(●)` chosen, `( )` not."""

    ON, OFF = "●", " "

    def render(self) -> Content:
        self.BUTTON_INNER = self.ON if self.value else self.OFF
        return super().render()


class Check(Checkbox):
    """`[X]` ticked, `[ ]` not."""

    ON, OFF = "X", " "

    def render(self) -> Content:
        self.BUTTON_INNER = self.ON if self.value else self.OFF
        return super().render()
