# Ablation "w/o GNN" at paper sizes (Paper Table II).
defaults:
  - cramp
use_gnn: false
