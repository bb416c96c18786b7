# Fixed random worlds for the whole run, no levels, no boosting (CurriculumConfig.fixed):
# every episode draws its size from fixed_size_range and its density from fixed_density_range.
kind: fixed                   # boosted (ranges widen with the level) | fixed (one range, no levels)
density_lo_base: 0.0          # fraction: lower density bound at level 0
density_lo_step: 0.05         # fraction added to the lower density bound per level
density_lo_max: 0.2           # fraction: cap of the lower density bound
density_hi_base: 0.1          # fraction: upper density bound at level 0
density_hi_step: 0.1          # fraction added to the upper density bound per level
density_hi_max: 0.6           # fraction: cap of the upper density bound
size_lo_base: 10              # cells: smallest map side at level 0
size_lo_step: 5               # cells added to the smallest map side per level
size_lo_max: 40               # cells: cap of the smallest map side
size_hi_base: 40              # cells: largest map side at level 0
size_hi_step: 5               # cells added to the largest map side per level
size_hi_max: 120              # cells: cap of the largest map side
fixed_density_range: [0.0, 0.3] # [lo, hi] fractions: the density range of kind=fixed
fixed_size_range: [10, 40]    # [lo, hi] cells: the map side range of kind=fixed
# The policy is built for one team size: the curriculum uses env.num_agents (env=paper: 8).
num_agents: ${env.num_agents} # agents per env (must equal env.num_agents)
patience: 1000                # episodes without improvement before the level rises
patience_growth: 1.5          # factor: patience <- ceil(patience * patience_growth) at each rise
max_episodes_per_level: 50000 # episodes: the level rises after this many at the latest
max_level: null               # level (int) the rise stops at (null: no limit)
reward_window: 100            # episodes in the mean total reward the improvement test compares
improvement_tolerance: 0.0    # reward: the mean must beat its best at this level by more than this
buffer_size: 256              # instances in the FIFO boost buffer of poor episodes (0: boosting off)
resample_prob: 0.0            # probability in [0, 1] that a reset replays a buffer entry (0: boosting off)
poor_rule: failed_or_low_reward # what makes an episode poor: failed | low_reward | failed_or_low_reward
poor_reward_k: 1.0            # std devs: low_reward means below mean - k * std of the recent rewards
poor_min_history: 20          # episodes at the level before the low_reward test applies
max_replays: 4                # replays of a buffer entry before it leaves the buffer
stats_window: 1000            # episodes: window of the logged success rate and boosted_share
per_batch_size: false         # switch: all envs of a worker share one map size per batch (no padding)
