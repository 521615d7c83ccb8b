# Submitit's local executor: every cell in its own process on this machine (the same path
# as on SLURM, without a scheduler). `python -m tacmc -m hydra/launcher=tacmc_local ...`
# Each job process sets up JAX itself on `import tacmc` (host devices from its CPUs, x64,
# the persistent compilation cache ~/.cache/tacmc/jax/<host>-<cpu>), before JAX starts.
defaults:
  - submitit_local

timeout_min: 240
tasks_per_node: 1
nodes: 1
name: tacmc
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
