# @package filter
# rigid lever arm in the filter model, 15 states
model: rigid
bias_states: false
