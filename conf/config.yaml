# tacmc default: the paper's §7 case (moored, sway 10°/6 s pitch, 12.5°/12 s roll,
# 5°/8 s yaw, slave at 60° azimuth, μ = [20′, 40′, 10′], flexure 10′/60 s,
# lever arm [10, 10, 5] m), 600 s, 256 realisations.
defaults:
  - tacmc_schema
  - scenario: moored
  - sensors: paper
  - master: strapdown
  - mc: default
  - _self_
