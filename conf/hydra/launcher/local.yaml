# Sweep points as parallel local processes through submitit (a laptop, or one node):
#   python -m cramp.train -m hydra/launcher=local seed=0,1
# Unlike Hydra's default (basic) launcher, which runs the jobs one after another in one
# process, every job runs in its own process at the same time. Logs are in
# <sweep dir>/.submitit/<job id>/.
defaults:
  - submitit_local

timeout_min: 60
cpus_per_task: 2
gpus_per_node: 0
mem_gb: 4
nodes: 1
tasks_per_node: 1
