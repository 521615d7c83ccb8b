# @package filter
# the scheme's channels, in row order (tacmc.matching)
matching: vel_rate_att
channels: [velocity, rate, attitude]
