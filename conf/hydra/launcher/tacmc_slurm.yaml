# SLURM through submitit: one job per cell, at most array_parallelism at once.
#   python -m tacmc -m hydra/launcher=tacmc_slurm hydra.launcher.partition=cpu \
#       hydra.sweep.dir=/scratch/$USER/table1 matching=vel_rate,vel_att ...
# Each job process sets up JAX itself on `import tacmc`, before JAX starts: one host device
# per CPU of its allocation (TACMC_HOST_DEVICES below, else the CPU affinity), x64, and a
# persistent compilation cache per node type under ~/.cache/tacmc/jax. Re-running the same
# command (same hydra.sweep.dir) skips the cells that are complete.
defaults:
  - submitit_slurm

timeout_min: 240
cpus_per_task: 16
mem_gb: 32
tasks_per_node: 1
nodes: 1
name: tacmc
array_parallelism: 64
max_num_timeout: 0
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
setup:
  - export TACMC_HOST_DEVICES=$SLURM_CPUS_PER_TASK
