# tacmc default: the paper's §7 case over a fleet of installations — moored, sway pitch
# 10°/6 s, roll 12.5°/12 s, yaw 5°/8 s; slave at 60° azimuth, the mounting misalignment μ
# drawn per realisation with the paper's [20′, 40′, 10′] as its σ (installation=paper: the
# paper's one μ in every realisation, as its Table 1), flexure 10′/60 s, lever arm
# [10, 10, 5] m; velocity + angular-rate matching, Kalman filter, lever arm compensated,
# 600 s of alignment, 256 realisations. Filter model: model=honest (the integrated
# flexure + lever-arm model with slave and master bias states and the increment rate row,
# 24 states, whose σ can be believed); the paper's 15-state model is model=rigid.
defaults:
  - tacmc_schema
  - scenario: moored
  - sensors: paper
  - master: strapdown
  - installation: fleet
  - filter: kf
  - matching: vel_rate
  - model: honest
  - tuning: physical
  - mc: default
  - _self_

hydra:
  callbacks:
    tacmc:
      # logs each job's JAX set-up; at the end of a multirun gathers SWEEP_DIR/dataset
      _target_: tacmc.cli.sweep.SweepCallback
      gather: true
