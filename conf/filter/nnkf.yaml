# @package filter
# neural-network-aided KF (tacmc.filters.nnkf): the state part of the KF with the gain from a
# small network trained on KF runs; σ from the training runs' KF σ schedule. The shipped
# weights are for the default study with vel_rate and with vel_att matching (chosen by the
# matching); retrain for any other filter set-up:
#   python -m tacmc.cli.train_nnkf --out nnkf_weights/vel_rate.npz matching=vel_rate
name: nnkf
options:
  weights: nnkf_weights/${filter.matching}.npz  # one file per matching scheme
