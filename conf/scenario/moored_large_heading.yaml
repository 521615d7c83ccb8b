# @package _global_
scenario: moored_large_heading
chain:
# The paper's §7 moored case, but the slave's initial heading known only to ±30° (uniform):
# the large-misalignment case of the nonlinear filters (filter=ukf, ssukf).
  motion:
    kind: moored
    sway: sinusoid
    sway_amp_deg: [10.0, 12.5, 5.0]   # pitch, roll, yaw
    sway_period_s: [6.0, 12.0, 8.0]
  slave_att_error_deg: [0.0, 0.0, 30.0]   # ENU rotation vector bound: heading ±30°
  slave_att_error_dist: uniform
  duration_s: 600.0
