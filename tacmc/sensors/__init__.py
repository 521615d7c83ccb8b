"""Sensors: what the master and slave IMUs and the data link add to the truth.

Enters: ideal angle and velocity increments (rad, m/s per IMU step). Leaves: measured
increments with bias, scale factor, axis misalignment, ARW/VRW, bias instability and
quantisation (:mod:`imu`, per sensor grade), and master data read Δt late through a delay
line (:mod:`delay`).
"""
