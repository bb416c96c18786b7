# CPU-scale boosted curriculum (CurriculumConfig.small): sizes 8..12 at level 0 up to 12..20,
# densities 0..0.1 up to 0.1..0.3, patience 20 episodes, window 10, at most 500 episodes a level.
kind: boosted                 # boosted (ranges widen with the level) | fixed (one range, no levels)
density_lo_base: 0.0          # fraction: lower density bound at level 0
density_lo_step: 0.05         # fraction added to the lower density bound per level
density_lo_max: 0.1           # fraction: cap of the lower density bound
density_hi_base: 0.1          # fraction: upper density bound at level 0
density_hi_step: 0.05         # fraction added to the upper density bound per level
density_hi_max: 0.3           # fraction: cap of the upper density bound
size_lo_base: 8               # cells: smallest map side at level 0
size_lo_step: 2               # cells added to the smallest map side per level
size_lo_max: 12               # cells: cap of the smallest map side
size_hi_base: 12              # cells: largest map side at level 0
size_hi_step: 2               # cells added to the largest map side per level
size_hi_max: 20               # cells: cap of the largest map side
fixed_density_range: [0.0, 0.3] # [lo, hi] fractions: the density range of kind=fixed
fixed_size_range: [10, 40]    # [lo, hi] cells: the map side range of kind=fixed
# The policy is built for one team size: the curriculum uses env.num_agents.
num_agents: ${env.num_agents} # agents per env (must equal env.num_agents)
patience: 20                  # episodes without improvement before the level rises
patience_growth: 1.5          # factor: patience <- ceil(patience * patience_growth) at each rise
max_episodes_per_level: 500   # episodes: the level rises after this many at the latest
max_level: null               # level (int) the rise stops at (null: no limit)
reward_window: 10             # episodes in the mean total reward the improvement test compares
improvement_tolerance: 0.0    # reward: the mean must beat its best at this level by more than this
buffer_size: 32               # instances in the FIFO boost buffer of poor episodes (0: boosting off)
resample_prob: 0.2            # probability in [0, 1] that a reset replays a buffer entry (0: boosting off)
poor_rule: failed_or_low_reward # what makes an episode poor: failed | low_reward | failed_or_low_reward
poor_reward_k: 1.0            # std devs: low_reward means below mean - k * std of the recent rewards
poor_min_history: 10          # episodes at the level before the low_reward test applies
max_replays: 4                # replays of a buffer entry before it leaves the buffer
stats_window: 200             # episodes: window of the logged success rate and boosted_share
per_batch_size: false         # switch: all envs of a worker share one map size per batch (no padding)
