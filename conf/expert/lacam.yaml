# Demonstrations from LaCAM (complete, not optimal; fast on crowded maps).
planner: lacam
p_demo: 0.5
time_limit: 5.0
inflation: 2.0
