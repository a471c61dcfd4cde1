"""The estimators, one module each: paper, endpoints, velocity (Sect. 3.1-3.3), four_param, ml, rls, umbmark.

Each takes tracks or a session and returns an `Estimate`; they import the estimation helpers
(tracks, stats, trajectory, result), `labtool.kinematics` and `labtool.session.data` only.
"""
