# @package filter
matching: vel_att
