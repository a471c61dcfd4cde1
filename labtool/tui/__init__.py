"""The Textual app (`labtool` with no arguments); the only package that imports Textual. See docs/tui.md.

May import the core packages (capture, estimation, export, files, kinematics, planning, session,
vision), `drivers` and `protocols`; never `labtool.commands`, which opens it, so that the app and
the CLI stay two callers of one core rather than one calling the other.
"""
