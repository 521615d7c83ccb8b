"""Truth: the ship's motion and the slave's error factors, and the ideal IMU outputs they
imply (inverse mechanisation).

Enters: the chain configuration in SI units and a realisation's random draw (sway phases,
mounting misalignment μ, flexure θ(t)). Leaves: per IMU step, the true attitude, velocity,
position of master and slave and their ideal angle / velocity increments (rad, m/s) —
:mod:`motion` (sway, heave, turns), :mod:`mounting` (nominal mounting and μ),
:mod:`flexure` (2nd-order Gauss–Markov θ), :mod:`lever_arm` (rigid and flexure-induced),
:mod:`imu_truth` (the increments).
"""
