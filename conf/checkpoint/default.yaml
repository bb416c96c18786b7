# <run dir>/checkpoints/ckpt-<frames>.pt, newest valid at <run dir>/checkpoints/latest.pt
# (schema: cramp.training.config.CheckpointConfig). Whichever of the two periods comes first.
dir: checkpoints              # folder under the run dir the checkpoints go to
every_iterations: 50          # iterations (int >= 1) between checkpoints
every_seconds: 120.0          # seconds of wall time between checkpoints
keep_last: 3                  # checkpoints (int >= 1) kept on disk, newest first
keep_best: true               # also keep best.pt: the weights of the best held-out evaluation so far
