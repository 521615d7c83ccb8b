# @package filter
matching: vel_sf
