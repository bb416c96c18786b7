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
  run:
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}
