# @package chain.errors
# A fleet of installations, the default: each realisation's mounting misalignment μ drawn
# from N(0, σ²), σ = the paper's [20′, 40′, 10′] per axis — an aircraft's installation
# error of the paper's size, unknown beforehand, which is what the filter's prior assumes
# (physical tuning: μ's P₀ = |μ|² + σ² per axis). The Monte Carlo then measures the
# filter over the installations it is built for, and its σ can be checked against the
# error (docs/filter.md, "How honest is each set-up"). installation=paper: the paper's one
# installation in every realisation (Table 1 and the paper's other studies).
mu_arcmin: [0.0, 0.0, 0.0]
mu_sigma_arcmin: [20.0, 40.0, 10.0]
