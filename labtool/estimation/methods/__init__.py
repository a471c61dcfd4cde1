"""The estimators, one module each: paper, endpoints, velocity (Sect. 3.1-3.3), four_param, ml, rls, umbmark.

Each takes tracks or a session and returns an `Estimate`; they import the estimation helpers
(tracks, stats, trajectory, identifiability, result), one another, `labtool.kinematics`,
`labtool.session.data` and `labtool.errors` only.
"""
