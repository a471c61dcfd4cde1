"""Kinematics of a differential-drive robot: its parameters, its profile, and dead reckoning.

The bottom of labtool: imports only `labtool.errors` and numpy.
"""
