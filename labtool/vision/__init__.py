"""The overhead camera: its model, its calibration, LED tracking and re-tracking of saved sessions.

Imports `drivers.camera` for frames, `labtool.kinematics`, `labtool.session` and `labtool.files`;
never `capture`, `tui` or `commands`.
"""
