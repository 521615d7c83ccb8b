# @package filter
# the integrated flexure + lever-arm model with slave gyro and accelerometer bias states
# (21 states): what the paper's case has in its truth (fixed slave biases, the flexure-
# induced arm). With filter.rate_h=increment the most nearly consistent set-up for
# vel_rate (docs/filter.md, "How honest is each set-up")
model: integrated
bias_states: true
