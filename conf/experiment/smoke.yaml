# @package _global_
# Seconds-long CI run through every stage: collection, demonstrations, update, eval, checkpoints.
defaults:
  - override /model: tiny
  - override /collector: single
  - override /expert: lacam

total_frames: 192
collector:
  envs_per_worker: 4
  steps_per_batch: 16
env:
  max_steps: 32
checkpoint:
  every_iterations: 1
eval:
  every_iterations: 2
  num_instances: 4
  max_steps: 32
pretrain:
  episodes: 8
  epochs: 1
  dagger_rounds: 1
  dagger_episodes: 2
  batch_episodes: 4
  planner: lacam
  max_minutes: 0  # no deadline: the phase is exactly reproducible (resume test)
  critic_warmup_iterations: 1  # the first RL iteration trains the critic only, the rest all
