"""The overhead camera: its model, its calibration, LED tracking and re-tracking of saved sessions.

Imports `drivers.camera` for frames, `labtool.kinematics` and `labtool.session`; never `capture`,
`tui` or `commands`.
"""
