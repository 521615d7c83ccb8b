# @package _global_
scenario: moored
chain:
# Paper §7: moored and swaying (one sinusoid per axis, random phases).
  motion:
    kind: moored
    sway: sinusoid
    sway_amp_deg: [10.0, 12.5, 5.0]   # pitch, roll, yaw
    sway_period_s: [6.0, 12.0, 8.0]
  duration_s: 600.0
