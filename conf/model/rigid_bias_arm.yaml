# @package filter
# rigid model, bias states and the lever-arm survey error (24 states); set
# chain.errors.lever_arm_sigma_m to the survey 1σ
model: rigid
bias_states: true
lever_arm_states: true
