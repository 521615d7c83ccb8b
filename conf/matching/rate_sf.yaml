# @package filter
# the scheme's channels, in row order (tacmc.matching)
matching: rate_sf
channels: [rate, specific_force]
