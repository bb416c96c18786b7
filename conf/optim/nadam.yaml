# PRIMAL's optimizer (NAdam, lr 2e-5) for paper-scale runs.
name: nadam
lr: 2.0e-05
weight_decay: 0.0
lr_schedule: constant
lr_end_factor: 0.1
max_grad_norm: 10.0
num_minibatches: 1
epochs: 1
