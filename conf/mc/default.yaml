# @package mc
n_realisations: 256
seed: 0
