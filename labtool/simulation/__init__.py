"""Simulated sessions straight from `drivers.sim`, for tests, benchmarks and the demo.

One simulator (`core.simulate_segments`) writes every kind through `labtool.session.writer`
like a real run, so what it makes is read back by the same reader: whole sessions from a path
plan (`sessions`, what `labtool simulate` writes) and segment sessions (`segments`: endpoints,
UMBmark squares, ...). May import kinematics, planning, session and drivers; not imported by
`estimation`.
"""
