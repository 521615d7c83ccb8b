# @package chain.master
type: strapdown
