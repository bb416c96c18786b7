# Smallest useful network: CI smoke runs and the resume test.
# 4 = PRIMAL's view (the paper's); 8 needs env.heuristic_channels=true (cost-to-go channels).
observation_channels: 4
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
