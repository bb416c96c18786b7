# <run dir>/checkpoints/ckpt-<frames>.pt, newest valid at <run dir>/checkpoints/latest.pt.
dir: checkpoints
every_iterations: 50
every_seconds: 120.0
keep_last: 3
