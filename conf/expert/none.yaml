# Pure reinforcement learning: no demonstration episodes.
planner: odrmstar
p_demo: 0.0
time_limit: 5.0
inflation: 2.0
