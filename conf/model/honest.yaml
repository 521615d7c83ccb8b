# @package filter
# the default: the most honest set-up the matching scheme and the filter allow
# (docs/filter.md, "How honest is each set-up"). The slave's gyro and accelerometer biases
# as states; model=auto: the integrated flexure + lever-arm model where the scheme has a
# velocity row, else rigid; rate_h=auto: the rate row in increment form with the master's
# gyro bias as states where the scheme has a rate row and the filter carries the noise
# cross-covariance (kf, fmkf: 24 states), else the nominal row (21 states). The paper's own
# 15-state model is model=rigid.
model: auto
bias_states: true
rate_h: auto
