# The CPU-sized CRAMP network (schema: cramp.models.config.ModelConfig): CNN -> LSTM -> GNN ->
# heads (Paper III-B, III-F, Fig. 3). model=cramp is the paper's sizes, model=tiny the CI one.
observation_channels: 4       # channels (int): 4 = PRIMAL's view (the paper's); 8 needs env.heuristic_channels=true
conv_channels: [16, 32]       # channels (2 ints): output widths of the two [Conv-Conv-Conv-ReLU-MaxPool] blocks
goal_embedding: 12            # units (int): width of the FC that encodes the goal vector before the merge
feature_dim: 128              # units (int): merged per-agent feature (LSTM input, GNN node feature; paper 512)
lstm_hidden: 128              # units (int): LSTM hidden size (paper 512)
lstm_layers: 1                # layers (int): stacked LSTM layers
use_gnn: true                 # switch: false is the "w/o GNN" ablation (Paper Table II)
gnn_dims: [64]                # units (ints): output widths of the graph-filter layers (paper: last one 128)
gnn_hops: 2                   # hops (int): K of each TAGConv filter sum_k h_k A^k
head_hidden: [128]            # units (ints): FC widths after the [LSTM, mean GNN] concatenation
valid_actions_only: true      # switch: sample only valid actions during training (PRIMAL does)
greedy_valid_only: true       # switch: mask invalid actions in the greedy evaluation policy
