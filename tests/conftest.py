import os

# the XLA CPU options tacmc.setup_process adds for a run (the vector width), set before
# JAX's backend starts, so that every program the tests compile is compiled as a run's
from tacmc.process import cpu_flags

os.environ["XLA_FLAGS"] = " ".join([os.environ.get("XLA_FLAGS", ""), *cpu_flags()]).strip()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
