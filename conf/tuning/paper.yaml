# @package filter
# the paper's P0/Q/R (section 7)
tuning: paper
