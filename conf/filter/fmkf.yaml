# @package filter
# fading-memory adaptive KF (tacmc.kf.fading_factor): P⁻ = λΦPΦᵀ + Q with λ ≥ 1 from
# the innovations; fading_max=1 makes it the plain KF
name: fmkf
