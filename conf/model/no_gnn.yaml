# Ablation "w/o GNN" at the CPU sizes of model/default.yaml.
defaults:
  - default
use_gnn: false
