# Paper sizes (Paper III-B, III-F, Fig. 3): CNN -> 512, LSTM 512, GNN -> 128. The conv widths
# follow PRIMAL, whose network Fig. 3 reproduces (RNN_SIZE/4 and RNN_SIZE/2 channels).
# 4 = PRIMAL's view (the paper's); 8 needs env.heuristic_channels=true (cost-to-go channels).
observation_channels: 4
conv_channels: [128, 256]
goal_embedding: 12
feature_dim: 512
lstm_hidden: 512
lstm_layers: 1
use_gnn: true
gnn_dims: [128, 128]
gnn_hops: 2
head_hidden: [512]
valid_actions_only: true
greedy_valid_only: true
