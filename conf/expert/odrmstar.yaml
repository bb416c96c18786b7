# Demonstrations from ODrM* (Paper III-C; PRIMAL: p_demo 0.5, inflation 2.0, 5 s).
planner: odrmstar
p_demo: 0.5
time_limit: 5.0
inflation: 2.0
