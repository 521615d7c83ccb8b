"""tacmc: Monte Carlo batch studies of shipboard INS transfer alignment, on JAX.

The package follows the chain: motion (ship truth) -> mounting/flexure/lever_arm (error
factors) -> imu_truth (inverse mechanisation) -> sensors (error model) -> strapdown /
platform (master and slave INS) -> delay (master data stream). See docs/conventions.md.
"""

import jax

# float64 throughout: a float32 latitude resolves only ~0.4 m, and the inverse-pair checks
# need ~1e-9 rad.
jax.config.update("jax_enable_x64", True)

__version__ = "0.1.0"
