# @package filter
# neural-network-aided KF (tacmc.filters.nnkf): the state part of the KF, with the KF's gain
# formula on a prior covariance from the training runs' KF schedule that a small network
# adapts to the epoch; no covariance propagation. Trained end to end through the closed loop
# on KF runs (docs/filter.md "NN-aided KF"). The weights file is chosen by the matching;
# shipped: vel_rate and vel_att with model=rigid; retrain for any other filter set-up:
#   python -m tacmc.cli.train_nnkf --out nnkf_weights/vel_rate.npz model=rigid matching=vel_rate
name: nnkf
options:
  weights: nnkf_weights/${filter.matching}.npz  # one file per matching scheme
