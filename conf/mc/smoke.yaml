# @package mc
n_realisations: 16
seed: 0
