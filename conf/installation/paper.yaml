# @package chain.errors
# The paper's one installation (§7): μ = [20′, 40′, 10′] in every realisation, as its
# Table 1. The Monte Carlo then measures the filter given that μ; the filter's σ is over
# its prior, so the two differ by the estimate's conditional bias (docs/filter.md).
mu_arcmin: [20.0, 40.0, 10.0]
mu_sigma_arcmin: [0.0, 0.0, 0.0]
