# Pure reinforcement learning: no demonstration episodes.
planner: odrmstar             # expert planner of the demonstrations: odrmstar | lacam
p_demo: 0.0                   # probability in [0, 1] that an episode replays the expert (0: pure RL)
time_limit: 5.0               # seconds per expert plan (a time-out makes the episode an RL one)
inflation: 2.0                # factor (>= 1): heuristic inflation of ODrM* (ODrM* only)
