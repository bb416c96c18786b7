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
# The blocking penalty stays off: the paper says agents "face penalties for hindering others"
# (III-E) but gives no value and leaves it out of its reward vector R (PRIMAL charges -1 per
# agent blocked by an agent staying on its goal). env.reward.blocking_enabled=true turns it on:
# -env.reward.blocking (default 1.0) to each agent labelled blocking after a step.
reward:
  blocking_enabled: false
