"""Devices: the Khepera II over pyserial, cameras over OpenCV, clocks; `sim/` is the simulated world.

Imports `protocols` and third-party libraries only, never `labtool`.
"""
