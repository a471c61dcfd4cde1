"""Capture: the engine that drives the robot and emits events, its subscribers, the rig, the run facade.

Where a run meets the devices: imports `drivers` (robot, camera, clock, the simulated lab),
`labtool.kinematics`, `planning`, `session`, `vision` and `simulation` (the simulated rig); never
`estimation`, `tui` or `commands`, so that recording a run does not depend on how it is analysed
or shown. Nothing in `estimation`, `vision` or `planning` imports it.
"""
