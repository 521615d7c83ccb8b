# @package filter
# fading-memory adaptive KF (tacmc.filters.fmkf): P⁻ = λΦPΦᵀ + Q with λ ≥ 1 from the
# innovations; options.max_factor=1 makes it the plain KF
name: fmkf
options:
  forgetting: 0.95  # forgetting factor b of the innovation covariance, in (0, 1)
  max_factor: 10.0  # largest fading factor λ
  threshold: 2.0  # windowed mean NIS per dof above which λ may exceed 1
