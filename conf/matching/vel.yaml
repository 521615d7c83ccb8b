# @package filter
matching: vel
