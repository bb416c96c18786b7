# Greedy evaluation on fixed held-out instances (null: as in env), capped at max_steps
# (schema: cramp.training.config.EvalConfig).
every_iterations: 25          # iterations (int) between evaluations (0: off)
num_instances: 32             # instances (int >= 1) in the held-out set, each played once
max_steps: 256                # steps (int) an evaluation episode may last (the paper's cap on 20x20)
seed: 1000003                 # seed (int) of the held-out instances; must differ from the training seed
size: null                    # cells: map side of the held-out instances (null: env.size)
density: null                 # fraction in [0, 1): obstacle density (null: env.density)
num_agents: null              # agents per instance (null: env.num_agents)
patience: 0                   # RL evaluations (int) in a row without a new best before RL stops (0: never)
