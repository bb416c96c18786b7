# One SLURM job per sweep point through hydra-submitit-launcher (docs/sweeps.md):
#   python -m cramp.train -m hydra/launcher=slurm hydra.launcher.partition=cpu curriculum=boosted,fixed
# Extends the plugin's `submitit_slurm` schema; every field below can be overridden with
# hydra.launcher.<field>=... . Resources are per job: the learner process plus
# collector.num_workers worker processes, each of which wants a core.
defaults:
  - submitit_slurm

timeout_min: 240
nodes: 1
tasks_per_node: 1
cpus_per_task: 8
mem_gb: 16
# The learner runs on the CPU (training `device` must be cpu), so no GPU by default. Set
# hydra.launcher.gpus_per_node=1 (and a partition that has GPUs) for jobs that can use one.
gpus_per_node: 0
partition: null
account: null
qos: null
# Sweep points running at once (SLURM array throttle).
array_parallelism: 64
# Commands run in the sbatch script before the job starts, e.g. activating the environment:
# hydra.launcher.setup='[source /path/to/venv/bin/activate]'
setup: null
# Signal SLURM sends before the time limit (submitit: USR2 by default) and how long before.
# This preset does not requeue (max_num_timeout 0): the job checkpoints and stops. For
# requeues, use hydra/launcher=slurm_preemptible.
signal_delay_s: 120
max_num_timeout: 0
additional_parameters:
  open-mode: append
