# Greedy evaluation on fixed held-out instances (null: as in env), capped at max_steps.
every_iterations: 25
num_instances: 32
max_steps: 256
seed: 1000003
size: null
density: null
num_agents: null
