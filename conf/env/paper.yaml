# The paper's evaluation scale (the 20x20 PICO maps of Table I, 8 agents, density 0.3).
defaults:
  - default
size: 20
max_steps: 256
density: 0.3
num_agents: 8
# The paper's four observation layers (true adds DHC's cost-to-go channels: 8 layers, and needs
# model.observation_channels=8).
heuristic_channels: false
