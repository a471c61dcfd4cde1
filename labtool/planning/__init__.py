"""Before the robot moves: paths as wheel-speed schedules, the operator's path choice, the arena, the bound.

Imports `labtool.kinematics`, the estimation helpers for the predicted bound and
`labtool.vision.camera_model` for the floor the camera sees; nothing from `capture`, `tui` or
`commands`.
"""
