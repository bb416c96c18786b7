# The training env (schema: cramp.training.config.TrainEnvConfig = cramp.envs.config.EnvConfig
# rules plus the random-instance distribution). The embedded default trains on a laptop CPU.
# env=paper is the paper's evaluation scale; env=no_crowd the "w/o crowd reward" ablation.
max_steps: 64                 # steps (int): an episode is cut after this many (paper: 256; eval.max_steps caps evaluation)
collision_system: priority    # priority (agents move one at a time in index order: PRIMAL, PICO) | soft (POGEMA's)
fov: 10                       # cells (int): side of the square observation window; the agent sits at (fov//2, fov//2)
max_neighbors: 8              # agents (int): cap on each agent's neighbours in the communication graph (Paper III-F)
blocking: all                 # which agents get a blocking label: all | on_goal (PRIMAL) | off (always 0)
blocking_threshold: 10        # steps (int): the detour length that makes an agent blocking
heuristic_channels: false     # true adds DHC's 4 cost-to-go channels (8 in all; needs model.observation_channels=8)
reward:                       # Paper III-E reward vector, per agent and step (schema: cramp.envs.config.RewardConfig)
  move: -0.3                  # reward: a successful move
  collision: -2.0             # reward: a failed move (replaces the move cost, as PRIMAL)
  stay_off_goal: -0.5         # reward: action 0 (stay) away from the goal
  stay_on_goal: 0.0           # reward: action 0 (stay) on the goal
  team: 20.0                  # reward: paid to every agent on the step all agents are on their goals
  crowd: 0.5                  # reward magnitude: -crowd entering, +crowd leaving a zeta-crowded window
  crowd_window: 5             # cells (odd int): side of the window the crowd term looks at, centred on the agent
  zeta_base: 0.7              # fraction: zeta = min(zeta_max, zeta_base + A / (H*W*(1-d) - A))
  zeta_max: 1.0               # fraction: cap of zeta (>= zeta_base)
  blocking: 1.0               # reward magnitude (>= 0): a blocking agent gets -blocking once per step (PRIMAL: 1)
  move_enabled: true          # switch: pay the move term
  collision_enabled: true     # switch: pay the collision term
  stay_enabled: true          # switch: pay the stay terms (off and on goal)
  team_enabled: true          # switch: pay the team term
  crowd_enabled: true         # switch: pay the crowd-aware term (false: the "w/o crowd reward" ablation)
  blocking_enabled: false     # switch: pay the blocking penalty (not in the paper's R; needs blocking != off)
size: 10                      # cells (int >= 2): side of the square random map
density: 0.1                  # fraction in [0, 1): obstacle density of the random map
num_agents: 4                 # agents (int >= 1) per env; must fit the map's free cells (2 per agent)
