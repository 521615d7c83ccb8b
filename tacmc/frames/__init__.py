"""Frames and the earth: rotations (DCM, quaternion, rotation vector, Euler angles),
the WGS-84 earth (radii, rates ω_ie, ω_en, normal gravity) and a CPU-friendly sin/cos pair.

Enters: angles (rad), positions (lat, lon rad; h m), velocities (m/s, ENU). Leaves: the
same in other representations. Conventions: docs/conventions.md (ENU, right–forward–up body
axes, yaw–pitch–roll, scalar-first Hamilton quaternions).
"""
