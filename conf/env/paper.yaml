# The paper's evaluation scale (the 20x20 PICO maps of Table I, 8 agents, density 0.3).
defaults:
  - default
size: 20
max_steps: 256
density: 0.3
num_agents: 8
