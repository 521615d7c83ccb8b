# @package filter
matching: vel_rate
