"""The session folder (docs/session-format.md): data, reader, writer, listing, playback as events.

Imports `labtool.kinematics` and `labtool.errors`; the playback module imports the
capture engine's event types (which carry no behaviour) so that a replay looks like a run.
"""
