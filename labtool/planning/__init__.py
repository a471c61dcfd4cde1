"""Before the robot moves: paths as wheel-speed schedules, the operator's path choice, the arena, the bound.

Imports `labtool.kinematics`, `labtool.session` and the estimation helpers for the predicted bound;
nothing from `capture`, `tui` or `commands`.
"""
