tensorboard: true
csv: true
console_every: 1
exp_name: cramp
