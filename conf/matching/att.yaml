# @package filter
matching: att
