"""The overhead camera: its model, its calibration, LED and tag tracking, re-tracking and recorded video.

Imports `drivers.camera` for frames, `labtool.kinematics`, `labtool.session` and `labtool.files`;
never `capture`, `tui` or `commands`.
"""
