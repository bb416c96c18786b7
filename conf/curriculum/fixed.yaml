# Fixed random worlds for the whole run, no levels, no boosting (CurriculumConfig.fixed):
# every episode draws its size from fixed_size_range and its density from fixed_density_range.
kind: fixed
density_lo_base: 0.0
density_lo_step: 0.05
density_lo_max: 0.2
density_hi_base: 0.1
density_hi_step: 0.1
density_hi_max: 0.6
size_lo_base: 10
size_lo_step: 5
size_lo_max: 40
size_hi_base: 40
size_hi_step: 5
size_hi_max: 120
fixed_density_range: [0.0, 0.3]
fixed_size_range: [10, 40]
# The policy is built for one team size: the curriculum uses env.num_agents (env=paper: 8).
num_agents: ${env.num_agents}
patience: 1000
patience_growth: 1.5
max_episodes_per_level: 50000
max_level: null
reward_window: 100
improvement_tolerance: 0.0
buffer_size: 256
resample_prob: 0.0
poor_rule: failed_or_low_reward
poor_reward_k: 1.0
poor_min_history: 20
max_replays: 4
stats_window: 1000
per_batch_size: false
