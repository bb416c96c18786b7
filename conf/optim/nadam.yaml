# PRIMAL's optimizer (NAdam, lr 2e-5) for paper-scale runs.
name: nadam                   # optimizer: adam | nadam
lr: 2.0e-05                   # learning rate (> 0)
weight_decay: 0.0             # L2 weight decay (>= 0)
lr_schedule: constant         # constant | linear | cosine, from lr to lr * lr_end_factor over total_frames
lr_end_factor: 0.1            # fraction in [0, 1]: the schedule's final lr over lr
max_grad_norm: 10.0           # gradient norm (> 0) clipped to before each step
num_minibatches: 1            # minibatches (int >= 1) of whole sequences per batch
epochs: 1                     # passes (int >= 1) over each batch per iteration
