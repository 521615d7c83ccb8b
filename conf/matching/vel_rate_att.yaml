# @package filter
matching: vel_rate_att
