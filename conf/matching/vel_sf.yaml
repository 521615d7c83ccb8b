# @package filter
# the scheme's channels, in row order (tacmc.matching)
matching: vel_sf
channels: [velocity, specific_force]
