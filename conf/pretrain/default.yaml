# Offline imitation pretraining before RL (docs/training.md "Pretraining"; schema:
# cramp.training.config.PretrainConfig): behaviour cloning on expert demonstrations of the
# env's distribution, then DAgger rounds, within max_minutes; RL fine-tuning with
# demonstrations (expert.p_demo) follows at finetune_lr.
episodes: 3000                # demonstrations (int >= 0) cloned before RL; 0 disables the phase
epochs: 3                     # passes (int) of behaviour cloning over the demonstrations
dagger_rounds: 1000           # rounds (int) of DAgger after cloning (max_minutes usually ends them first)
dagger_episodes: 64           # episodes (int >= 1) the policy plays per DAgger round for the expert to label
max_minutes: 13.0             # minutes of wall time for the whole phase (0: no limit)
batch_episodes: 64            # episodes (int >= 1) per minibatch (whole episodes)
lr: 0.002                     # learning rate of the pretraining optimizer
finetune_lr: 3.0e-05          # learning rate of the RL that follows (null: optim.lr)
planner: odrmstar             # expert that writes the demonstrations and labels: odrmstar | lacam
time_limit: 5.0               # seconds per demonstration plan
dagger_time_limit: 1.0        # seconds per DAgger label plan
dataset: null                 # path of the .npz demonstration cache (null: <run dir>/demonstrations.npz)
only: false                   # switch: stop the run after the phase (checkpointed), no RL
ema_decay: 0.995              # per update, in [0, 1): EMA of the weights over the cloning updates (0: off)
critic_coeff: 0.5             # weight (>= 0) of the value-head fit to the demonstrations' discounted returns
critic_warmup_iterations: 50  # RL iterations (int) after the phase that update the value head only
# Several instance distributions at once: a list of {size, density, num_agents} mappings,
# each optionally with planner, episodes, max_steps (defaults: the keys above, env.max_steps).
# One demonstration cache per component in the directory `dataset` (null: the run dir);
# DAgger round r plays component r mod K. Empty: train on `env` alone.
mixture: []                   # list of {size, density, num_agents[, planner, episodes, max_steps]}
# Model weights to start from on a fresh run (checkpoint file or run dir; same model config).
init_from: null               # checkpoint file or run dir (null: random initial weights)
# >0: a DAgger round trains on its new batches plus a seeded sample of older ones, this many
# in all (0: one epoch over every batch so far, slower with every round).
round_batches: 32             # batches (int) per DAgger round's epoch (0: every batch so far)
# null or lacam / odrmstar: labels the demonstrations and DAgger states `planner` does not
# solve in its limit (LaCAM behind ODrM* answers dense teams in ms); labels counted by source.
fallback_planner: null        # null | lacam | odrmstar: second expert for what `planner` does not solve
# Hard-state relabelling in every DAgger round (0: off): every relabel_every steps the
# relabel_planner solves the policy's state; each episode's worst window (more than
# relabel_threshold steps lost against the expert) becomes an expert episode from there,
# at most relabel_share of all batches.
relabel_every: 0              # steps (int) between relabelled states (0: off)
relabel_threshold: 3          # steps (int) lost against the expert that make a window worth relabelling
relabel_share: 0.25           # fraction in (0, 1]: cap on relabelled episodes among all batches
relabel_planner: lacam        # expert that solves the relabelled states: lacam | odrmstar
relabel_time_limit: 2.0       # seconds per relabelling plan
# How the policy acts in the DAgger rounds: greedy or sample (at dagger_temperature),
# through the CS-PIBT shield or not (train for the execution that will be shipped).
dagger_decode: greedy         # greedy (argmax) | sample (softmax(logits / dagger_temperature))
dagger_temperature: 1.0       # temperature (> 0) of dagger_decode=sample
dagger_shield: false          # switch: act through the CS-PIBT shield in the DAgger rounds
dagger_swap: false            # switch: the DAgger shield uses PIBT's swap technique (needs dagger_shield)
dagger_mask: null             # null (the model's greedy mask: valid or none) | valid | walls | none
dagger_guidance: 0.0          # >= 0: cost-to-go guidance of the DAgger ranking (Execution.guidance)
dagger_first_component: 0     # mixture index (int >= 0) of the first DAgger round; round r plays (this + r) mod K
