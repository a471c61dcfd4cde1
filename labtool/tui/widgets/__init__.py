"""Widgets of the app: the step bar, the toggles and the terminal plots.

Reusable pieces that know no step: they import Textual, Rich, textual-plotext, numpy and
`labtool.planning.arena` (the floor the plots draw), never a screen or `labtool.tui.app`.
"""
