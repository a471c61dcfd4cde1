"""Whole simulated sessions and segment sessions, straight from `drivers.sim` (tests, benchmarks, the demo).

Writes through `labtool.session.writer` like a real run, so what it makes is read back by the same
reader. Not imported by `estimation`.
"""
