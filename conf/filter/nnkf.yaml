# @package filter
# neural-network-aided KF (tacmc.filters.nnkf): the state part of the KF, with the KF's gain
# formula on a prior covariance from the training runs' KF schedule that a small network
# adapts to the epoch; no covariance propagation. Trained end to end through the closed loop
# on KF runs (docs/filter.md "NN-aided KF"). The weights file is chosen by the matching;
# shipped: vel_rate and vel_att, trained with installation=paper model=rigid; retrain for
# any other set-up:
#   python -m tacmc.cli.train_nnkf --out nnkf_weights/NAME.npz installation=paper model=rigid matching=NAME
name: nnkf
options:
  weights: nnkf_weights/${filter.matching}.npz  # one file per matching scheme
  # the file runs only on the setup it was trained on (the chain, sensors, installation,
  # tuning: refused in one line naming the first key that differs); true runs it elsewhere
  allow_other_setup: false
