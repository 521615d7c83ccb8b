# @package filter
# unscented KF, scaled sigma points (2n+1; tacmc.filters.ukf), on the nonlinear
# large-misalignment model (φ composed as a rotation; tacmc.filters.error_model.propagate_large);
# misalignment=small runs it on the linear model, where it equals the KF
name: ukf
misalignment: large
options:
  alpha: 1.0  # spread α
  beta: 2.0  # prior β (2: Gaussian)
  kappa: 0.0  # secondary scaling κ
