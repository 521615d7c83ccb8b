# @package filter
# spherical-simplex unscented KF (n+2 sigma points; tacmc.sigma_point.simplex), on the
# nonlinear large-misalignment model; misalignment=small: the linear model
name: ssukf
misalignment: large
ssukf_w0: 0.0
