"""Analysis: what the Monte Carlo answers slowly, from one deterministic run of the linear
error model.

Enters: a validated study (:class:`tacmc.schema.Study`, the same configuration as
``python -m tacmc``). Leaves: tables in SI units (rad, rad/s, m/s, s) —

* :mod:`covariance` — the actual RMS of every estimated quantity over time, from the joint
  second moment of the true error state (:mod:`truth_model`) and the filter's estimate,
  propagated with the filter's own gains, averaged over the ship-motion ensemble;
* :mod:`budget` — the share of each error source in each final mean-square error;
* :mod:`observability` — per state and matching scheme, σ(t)/σ(0) and the directions the
  measurements leave unobserved;
* :mod:`sensitivity` — derivatives and elasticities of each final RMS and filter σ with
  respect to the configuration's numbers and the filter's tuning factors, by reverse-mode
  (``jax.jacrev``) or forward-mode automatic differentiation through the analysis;
* :mod:`optimise` — the tuning factors that minimise a final predicted RMS (L-BFGS-B with
  those derivatives); :mod:`tuned` runs the Monte Carlo of the tuned filter and
  :mod:`compare` sets the predicted RMS beside the Monte Carlo's.

``python -m tacmc.analysis covariance|budget|observability|sensitivity|optimise [overrides]``
writes
them as Parquet tables into the run directory (docs/analysis.md).
"""
