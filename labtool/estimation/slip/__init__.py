"""The model with wheel slip: a pose graph whose odometry is a random walk and whose camera is white.

On a real robot the error that matters is often not the camera's but the wheels': slip, an uneven
floor and tyre compression make the rolled distance the encoder's plus a random walk, which a
white-noise likelihood (`labtool.estimation.methods.ml` as it fits first) has no term for. Here the
robot's pose at every camera time is a variable; consecutive poses are tied by an odometry factor
(the encoders' relative motion, whose noise grows with the distance each wheel rolled) and each pose
by a pose factor (the camera, white noise, through the marker's pose on the robot). The radii, the
wheelbase, the marker and the noise levels are estimated together:

- `factors`: the two kinds of factor of one track, their residuals, Jacobians and noise;
- `solver`: Gauss-Newton on the block-tridiagonal normal equations (banded Cholesky, the global
  parameters by a Schur complement), and the marginal likelihood of the noise levels;
- `fit`: the noise levels by maximum likelihood, the parameters at them, and the covariance, which
  is the Cramér-Rao bound of this model at the estimated noise.

With no slip the model is the white-noise one, and `ml` keeps its white-noise fit (docs/estimation.md).
Imports `labtool.estimation` helpers (tracks, trajectory, stats, result) and `labtool.kinematics`
only; its modules import scipy, so `ml` imports them on first use (0.4 s that a session without
slip need not pay).
"""

MODEL = "white camera noise and wheel slip"  # `model` of an estimate fitted with it (results.json)
MODEL_POSITIONS = "white position noise, no heading, and wheel slip"  # the same on positions only
MODEL_DRIFT = "pose source drift and wheel slip"  # the same with an odometry-like source's drift
