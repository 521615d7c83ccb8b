# @package filter
# the paper's integrated flexure + lever-arm model (ref. [7]): theta reaches the velocity row
model: integrated
bias_states: false
