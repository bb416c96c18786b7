# Where metrics go (schema: cramp.training.config.LoggerConfig): files in the run dir and a
# console line.
tensorboard: true             # switch: tensorboard event files in the run dir
csv: true                     # switch: <run dir>/metrics.csv
console_every: 1              # iterations (int) between console lines (0: silent)
exp_name: cramp               # experiment name (multirun folder multirun/<exp_name>, logger run name)
