# @package filter
# spherical-simplex unscented KF (n+2 sigma points; tacmc.filters.ssukf), on the
# nonlinear large-misalignment model; misalignment=small: the linear model
name: ssukf
misalignment: large
options:
  w0: 0.0  # centre weight, in [0, 1)
