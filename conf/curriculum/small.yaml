# CPU-scale boosted curriculum (CurriculumConfig.small): sizes 8..12 at level 0 up to 12..20,
# densities 0..0.1 up to 0.1..0.3, patience 20 episodes, window 10, at most 500 episodes a level.
kind: boosted
density_lo_base: 0.0
density_lo_step: 0.05
density_lo_max: 0.1
density_hi_base: 0.1
density_hi_step: 0.05
density_hi_max: 0.3
size_lo_base: 8
size_lo_step: 2
size_lo_max: 12
size_hi_base: 12
size_hi_step: 2
size_hi_max: 20
fixed_density_range: [0.0, 0.3]
fixed_size_range: [10, 40]
# The policy is built for one team size: the curriculum uses env.num_agents.
num_agents: ${env.num_agents}
patience: 20
patience_growth: 1.5
max_episodes_per_level: 500
max_level: null
reward_window: 10
improvement_tolerance: 0.0
buffer_size: 32
resample_prob: 0.2
poor_rule: failed_or_low_reward
poor_reward_k: 1.0
poor_min_history: 10
max_replays: 4
stats_window: 200
per_batch_size: false
