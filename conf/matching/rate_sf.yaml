# @package filter
matching: rate_sf
