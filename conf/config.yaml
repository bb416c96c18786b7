# cramp training: `python -m cramp.train [group=option] [key=value ...]` (docs/training.md).
# The embedded default trains on a laptop CPU: 10x10 maps, 4 agents, obstacle density 0.1.
defaults:
  - _self_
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

# Offline imitation pretraining before RL (docs/training.md "Pretraining"): behaviour cloning
# on expert demonstrations of the env's distribution, then DAgger rounds, within max_minutes;
# RL fine-tuning with demonstrations (expert.p_demo) follows at finetune_lr.
pretrain:
  episodes: 3000
  epochs: 3
  dagger_rounds: 1000
  dagger_episodes: 64
  max_minutes: 13.0
  batch_episodes: 64
  lr: 0.002
  finetune_lr: 3.0e-05
  planner: odrmstar
  time_limit: 5.0
  dagger_time_limit: 1.0
  dataset: null
  only: false
  ema_decay: 0.995
  critic_coeff: 0.5
  critic_warmup_iterations: 50
  # Several instance distributions at once: a list of {size, density, num_agents} mappings,
  # each optionally with planner, episodes, max_steps (defaults: the keys above, env.max_steps).
  # One demonstration cache per component in the directory `dataset` (null: the run dir);
  # DAgger round r plays component r mod K. Empty: train on `env` alone.
  mixture: []
  # Model weights to start from on a fresh run (checkpoint file or run dir; same model config).
  init_from: null
  # >0: a DAgger round trains on its new batches plus a seeded sample of older ones, this many
  # in all (0: one epoch over every batch so far, slower with every round).
  round_batches: 32
  # null or lacam / odrmstar: labels the demonstrations and DAgger states `planner` does not
  # solve in its limit (LaCAM behind ODrM* answers dense teams in ms); labels counted by source.
  fallback_planner: null
  # Hard-state relabelling in every DAgger round (0: off): every relabel_every steps the
  # relabel_planner solves the policy's state; each episode's worst window (more than
  # relabel_threshold steps lost against the expert) becomes an expert episode from there,
  # at most relabel_share of all batches.
  relabel_every: 0
  relabel_threshold: 3
  relabel_share: 0.25
  relabel_planner: lacam
  relabel_time_limit: 2.0
  # How the policy acts in the DAgger rounds: greedy or sample (at dagger_temperature),
  # through the CS-PIBT shield or not (train for the execution that will be shipped).
  dagger_decode: greedy
  dagger_temperature: 1.0
  dagger_shield: false
