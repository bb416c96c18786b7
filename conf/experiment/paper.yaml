# @package _global_
# Paper scale (Paper III-B): CRAMP network, T=256-step batches, NAdam, ODrM* demonstrations.
defaults:
  - override /env: paper
  - override /model: cramp
  - override /collector: sync
  - override /optim: nadam
  - override /expert: odrmstar

collector:
  num_workers: 2
  envs_per_worker: 4
  steps_per_batch: 256
eval:
  every_iterations: 20
  num_instances: 100
