# @package filter
# the scheme's channels, in row order (tacmc.matching)
matching: vel
channels: [velocity]
