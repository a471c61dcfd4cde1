"""Sessions from other tools' recordings: one module per foreign format (ROS bags, ROS controller files).

Each importer turns the other tool's data into labtool's own model -- wheel counts and poses on
one clock (`recording.Recording`) -- and writes it as an ordinary session folder through
`labtool.session.writer`, so that every command reads an import as it reads a run. Imports
`labtool.session`, `labtool.kinematics` and `labtool.errors`; never the estimation, the capture,
the app or the commands.
"""
