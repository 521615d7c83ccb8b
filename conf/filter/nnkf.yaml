# @package filter
# neural-network-aided KF (tacmc.filters.nnkf): the state part of the KF with the gain from a
# small network trained end to end through the closed-loop state recursion on KF runs; σ from
# the training runs' KF σ schedule. The weights file is chosen by the matching; shipped: the
# default study with vel_rate matching only (short of the KF held out; vel_att weights trained
# the same way diverged held out and are not shipped; docs/filter.md "NN-aided KF"); retrain
# for any other filter set-up:
#   python -m tacmc.cli.train_nnkf --out nnkf_weights/vel_rate.npz matching=vel_rate
name: nnkf
options:
  weights: nnkf_weights/${filter.matching}.npz  # one file per matching scheme
