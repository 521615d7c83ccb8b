# @package _global_
scenario: sailing_turn
chain:
# Sailing at 10 m/s in an irregular sea (eq. 1 spectrum), heaving, with a 90° turn to port.
  motion:
    kind: sailing
    sway: spectrum
    speed_mps: 10.0
    course_deg: 0.0
    turn_angle_deg: 90.0
    turn_start_s: 200.0
    turn_duration_s: 60.0
    heave_amp_m: 1.0
    heave_period_s: 9.0
  duration_s: 600.0
