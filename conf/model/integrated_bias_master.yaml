# @package filter
# the honest set-up of the paper's case with rate matching (docs/filter.md, "How honest is
# each set-up"): the integrated flexure + lever-arm model, the slave's gyro and accelerometer
# biases and the master's gyro bias as states (24), and the rate row in increment form,
# whose noise is the master's (its ARW, scale factor and misalignment). Needs a filter that
# carries P and the cross-covariance (kf, fmkf, ukf, ssukf)
model: integrated
bias_states: true
master_bias_states: true
rate_h: increment
