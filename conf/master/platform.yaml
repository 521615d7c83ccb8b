# @package chain.master
type: platform
platform_grade: platform_navigation
