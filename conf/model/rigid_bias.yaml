# @package filter
# rigid model plus slave gyro and accelerometer bias states (21 states)
model: rigid
bias_states: true
