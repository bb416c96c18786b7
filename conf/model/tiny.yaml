# Smallest useful network: CI smoke runs and the resume test.
conv_channels: [8, 16]
goal_embedding: 4
feature_dim: 32
lstm_hidden: 32
lstm_layers: 1
use_gnn: true
gnn_dims: [16]
gnn_hops: 1
head_hidden: [32]
valid_actions_only: true
greedy_valid_only: true
