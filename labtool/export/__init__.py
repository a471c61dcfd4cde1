"""What leaves labtool: ROS parameters, MATLAB, CSV, the HTML report, and the result tables of CLI and app.

Imports the core (`estimation`, `session`, `kinematics`, `files` for the --out paths); never
Textual, so that scripts export without a terminal library.
"""
