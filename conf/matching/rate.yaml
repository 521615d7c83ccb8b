# @package filter
matching: rate
