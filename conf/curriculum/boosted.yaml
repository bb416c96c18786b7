# Boosted curriculum, the paper's constants (Paper III-G; cramp.curriculum.CurriculumConfig.paper).
# Level sigma: density [min(0.05 s, 0.2), min(0.1 + 0.1 s, 0.6)], size [min(10 + 5 s, 40),
# min(40 + 5 s, 120)]; the level rises after `patience` episodes without improvement of the mean
# total reward over `reward_window` episodes, or after `max_episodes_per_level`; n <- 1.5 n.
# Poor episodes go into a buffer of `buffer_size` and are replayed with `resample_prob`.
# docs/curriculum.md explains every field; docs/sweeps.md the training side.
kind: boosted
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
resample_prob: 0.2
poor_rule: failed_or_low_reward
poor_reward_k: 1.0
poor_min_history: 20
max_replays: 4
stats_window: 1000
# true: all envs of a worker share one map size per batch (no padding cost; see docs/sweeps.md).
per_batch_size: false
