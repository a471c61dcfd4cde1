"""The session folder (docs/session-format.md): data, reader, writer, listing, results.json, playback.

Imports `labtool.kinematics`, `labtool.files` and `labtool.errors`; the playback module imports
the capture engine's event types (which carry no behaviour) so that a replay looks like a run.
"""
