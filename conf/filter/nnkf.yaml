# @package filter
# neural-network-aided KF (tacmc.filters.nnkf): the state part of the KF with the gain from a
# small network trained on KF runs; σ from the training runs' KF σ schedule. The weights file
# is chosen by the matching; shipped: the default study with vel_rate matching only (vel_att
# weights diverged held out, docs/studies.md); retrain for any other filter set-up:
#   python -m tacmc.cli.train_nnkf --out nnkf_weights/vel_rate.npz matching=vel_rate
name: nnkf
options:
  weights: nnkf_weights/${filter.matching}.npz  # one file per matching scheme
