"""Capture: the engine that drives the robot and emits events, its subscribers, the rig, the run facade.

The only labtool package that talks to devices (through `drivers`). It may import every core
package below it; nothing in `estimation`, `vision` or `planning` imports it.
"""
