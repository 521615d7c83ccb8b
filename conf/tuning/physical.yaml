# @package filter
# P0/Q/R derived from the configured sensors, error factors and filter rate
tuning: physical
