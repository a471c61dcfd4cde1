"""The session folder (docs/session-format.md): data, reader, writer, listing, results.json, playback.

Imports `labtool.kinematics`, `labtool.files` and `labtool.errors`, and `drivers.clock`, on which
`playback` paces a saved session at 1x. The events a run emits (`events`) live here rather than
in `labtool.capture`, so that a replay yields the same types as a run without the session
package knowing the engine.
"""
