# @package filter
# unscented KF, scaled sigma points (2n+1; tacmc.sigma_point.scaled), on the nonlinear
# large-misalignment model (φ composed as a rotation; tacmc.error_model.propagate_large);
# misalignment=small runs it on the linear model, where it equals the KF
name: ukf
misalignment: large
ukf_alpha: 1.0
ukf_beta: 2.0
ukf_kappa: 0.0
