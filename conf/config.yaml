# cramp training: `python -m cramp.train [group=option] [key=value ...]` (docs/training.md).
# The embedded default trains on a laptop CPU: 10x10 maps, 4 agents, obstacle density 0.1.
defaults:
  - _self_
  # Offline imitation pretraining before RL (conf/pretrain/default.yaml; pretrain.episodes=0: off).
  - pretrain: default
  - env: default
  - model: default
  - loss: default
  - expert: odrmstar
  - collector: sync
  - optim: adam
  - logger: default
  - checkpoint: default
  - eval: default
  # Boosted curriculum (Paper III-G): curriculum=boosted | fixed | small; null trains on env.size.
  - curriculum: null
  - experiment: null

seed: 0
device: cpu
# Stop after this many env-steps (0: run until SIGINT/SIGTERM) or minutes of wall time (0: no limit).
total_frames: 0
max_minutes: 0.0
# Continue from <run dir>/checkpoints/latest.pt (or the newest valid older checkpoint).
resume: false
# torch.use_deterministic_algorithms and single-threaded learner: bit-exact reruns and resumes.
deterministic: false

hydra:
  job:
    chdir: false
    config:
      override_dirname:
        # Keys that do not change what a run learns stay out of sweep job directory names, so a
        # longer or resumed run of the same point finds the same directory (docs/sweeps.md).
        exclude_keys:
          - resume
          - total_frames
          - max_minutes
          - logger.console_every
          - logger.tensorboard
          - logger.csv
          - checkpoint.every_iterations
          - checkpoint.every_seconds
          - checkpoint.keep_last
          - collector.timeout_s
          - eval.every_iterations
  run:
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}
  # Multirun (-m): one deterministic directory per point, named by its overrides (sorted) and
  # always the seed, e.g. multirun/cramp/curriculum=boosted,env.reward.zeta_base=0.5,seed=0.
  sweep:
    dir: multirun/${logger.exp_name}
    subdir: ${hydra:job.override_dirname}
  sweeper:
    params:
      # Every multirun job gets seed=<seed> (so the seed is always in its directory name) and
      # resume=true (a requeued or re-run job continues from its newest valid checkpoint; a
      # fresh directory starts fresh). Command-line values win over these.
      seed: ${seed}
      resume: "true"
